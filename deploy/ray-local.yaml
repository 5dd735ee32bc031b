# `ray up` for a fixed set of existing machines (on-premise, lab boxes, rented servers):
# provider `local`, no autoscaling beyond the listed hosts. Run from the repo root:
#
#   ray up deploy/ray-local.yaml
#   ray dashboard deploy/ray-local.yaml        # SSH tunnel: dashboard + job API on 127.0.0.1:8265
#   ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
#       afterstate train --algo as-sac --env Pendulum-v1 --steps 20000 --seed 0 \
#       --run-dir /home/afterstate/afterstate-runs/as-sac-s0
#   ray down deploy/ray-local.yaml
#
# Replace the addresses and the key path below with yours. Requirements on every machine:
# Linux, Python 3.10+ (python3-venv), rsync, and an SSH login for `ssh_user` with the key below
# (this machine holds the private key; only its public half goes to the nodes).
#
# Security: Ray has no authentication. The machines must share a private network (or a VPN)
# that nothing else can reach; allow all TCP between them and nothing from outside but SSH.
# The dashboard (8265) binds to the head's loopback and is reached through `ray dashboard`.
# `ray up` / `ray down` run `ray stop` on each listed machine: it ends every Ray process there,
# so list only machines that this cluster has to itself.

cluster_name: afterstate-local

provider:
  type: local
  # Private addresses (RFC 1918) of the machines: placeholders, replace them.
  head_ip: 10.0.0.10
  worker_ips:
    - 10.0.0.11
    - 10.0.0.12
    - 10.0.0.13

auth:
  ssh_user: afterstate
  # A path on this machine, never the key itself. Placeholder: point it at your key.
  ssh_private_key: ~/.ssh/afterstate_cluster_ed25519

# A manually managed local cluster keeps every listed worker running (min_workers defaults
# to the number of worker_ips); keep max_workers equal to it.
max_workers: 3
upscaling_speed: 1.0
idle_timeout_minutes: 5

# The repository, synced to every node and installed there in a virtual environment.
file_mounts:
  "~/afterstate-rl": "."
cluster_synced_files: []
file_mounts_sync_continuously: false
rsync_exclude:
  - ".git"
  - ".venv"
  - "runs"
  - "data"
  - "**/__pycache__"
rsync_filter:
  - ".gitignore"

initialization_commands: []

# Same stack as deploy/Dockerfile (CPU build of torch, pinned Ray), in ~/.venvs/afterstate.
# The venv's bin/ goes first on PATH through ~/.bashrc, which Ray sources before each command,
# so `ray` below and `afterstate` in submitted jobs resolve to it.
setup_commands:
  - test -x ~/.venvs/afterstate/bin/python || python3 -m venv ~/.venvs/afterstate
  - >-
    grep -qs 'afterstate-rl venv' ~/.bashrc ||
    echo 'export PATH="$HOME/.venvs/afterstate/bin:$PATH"  # afterstate-rl venv' >> ~/.bashrc
  - >-
    ~/.venvs/afterstate/bin/pip install --index-url https://download.pytorch.org/whl/cpu
    torch==2.13.0
  - ~/.venvs/afterstate/bin/pip install -e ~/afterstate-rl "ray[default]==2.61.0"
head_setup_commands: []
worker_setup_commands: []

# The commands tests/test_deploy.py runs on one machine (with test ports and --block added).
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --head --port=6379
    --autoscaling-config=~/ray_bootstrap_config.yaml
    --dashboard-host=127.0.0.1 --dashboard-port=8265
    --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - >-
    ray start --address=$RAY_HEAD_IP:6379
    --disable-usage-stats
