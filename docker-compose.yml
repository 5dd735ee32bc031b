# A local Ray cluster for afterstate-rl: one head, N workers, all from deploy/Dockerfile.
#
#   docker compose up -d --scale worker=4          # build the image, start head + 4 workers
#   docker compose run --rm train                  # submit the default training job
#   docker compose run --rm train afterstate train --algo as-td3 --env Pendulum-v1 \
#       --steps 20000 --seed 1 --run-dir /app/runs/as-td3-s1
#   docker compose down                            # stop (add -v to also drop the volumes)
#
# GPUs on this host: TORCH_VARIANT=cuda docker compose up ... builds the CUDA image; give the
# workers the GPUs with `gpus: all` in a docker-compose.override.yml (NVIDIA container toolkit).
#
# Dashboard and job API: http://127.0.0.1:8265 on this host only (Ray has no authentication
# unless token auth is on: never publish it on 0.0.0.0). The GCS (6379) and client (10001) ports stay inside the
# compose network. More in deploy/README.md.

name: afterstate-rl

x-node: &node
  image: afterstate-rl:0.1.0-${TORCH_VARIANT:-cpu}
  build:
    context: .
    dockerfile: deploy/Dockerfile
    args:
      TORCH_VARIANT: ${TORCH_VARIANT:-cpu}
  init: true
  restart: unless-stopped
  stop_grace_period: 30s
  # Ray's object store lives in /dev/shm (Docker's default is 64 MB). Each node's store is
  # set with --object-store-memory (RAY_OBJECT_STORE_BYTES, default 1 GB); keep shm_size
  # above it, or Ray falls back to a much slower store on disk. Raise both together.
  shm_size: ${RAY_SHM_SIZE:-2gb}
  security_opt:
    - no-new-privileges:true
  environment: &ray-env
    RAY_USAGE_STATS_ENABLED: "0"
    # Optional token authentication (deploy/README.md, "Security"): taken from the shell that
    # runs `docker compose`, left unset when it is not set there. No value is stored here.
    RAY_AUTH_MODE:
    RAY_AUTH_TOKEN:
  volumes:
    - runs:/app/runs
    - data:/app/data

services:
  head:
    <<: *node
    command:
      - ray
      - start
      - --head
      - --port=6379
      # 0.0.0.0 inside the container so Docker can forward to it; the host side of the
      # port mapping below is bound to loopback only.
      - --dashboard-host=0.0.0.0
      - --dashboard-port=8265
      - --num-cpus=${RAY_HEAD_NUM_CPUS:-1}
      - --object-store-memory=${RAY_OBJECT_STORE_BYTES:-1000000000}
      - --disable-usage-stats
      - --block
    ports:
      - "127.0.0.1:8265:8265"
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8265/api/gcs_healthz', timeout=5)"
      interval: 5s
      timeout: 10s
      retries: 30
      start_period: 30s

  worker:
    <<: *node
    # No container_name, hostname or host ports: `docker compose up --scale worker=N` works.
    command:
      - ray
      - start
      - --address=head:6379
      - --num-cpus=${RAY_WORKER_NUM_CPUS:-2}
      - --object-store-memory=${RAY_OBJECT_STORE_BYTES:-1000000000}
      - --disable-usage-stats
      - --block
    depends_on:
      head:
        condition: service_healthy
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:52365/api/local_raylet_healthz', timeout=5)"
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 30s

  # A one-shot client that submits a job to the head and follows its logs. The job runs on
  # the cluster and writes to the `runs` volume (/app/runs). Started only when asked for:
  #   docker compose run --rm train [afterstate train ...]
  train:
    image: afterstate-rl:0.1.0-${TORCH_VARIANT:-cpu}
    # Built by head/worker; never pulled from a registry.
    pull_policy: never
    profiles: ["train"]
    environment: *ray-env
    depends_on:
      head:
        condition: service_healthy
    entrypoint:
      - ray
      - job
      - submit
      - --address=http://head:8265
      - --
    command:
      - afterstate
      - train
      - --algo
      - as-sac
      - --env
      - Pendulum-v1
      - --steps
      - "20000"
      - --seed
      - "0"
      - --run-dir
      - /app/runs/compose-as-sac-pendulum-s0

volumes:
  runs:
  data:
