# `ray up` cluster for afterstate-rl on AWS: a CPU head, autoscaled CPU and GPU workers, all
# running the image built from deploy/Dockerfile. Run every command from the repo root:
#
#   ray up deploy/ray-aws.yaml                 # start / update the cluster
#   ray dashboard deploy/ray-aws.yaml          # SSH tunnel: dashboard + job API on 127.0.0.1:8265
#   ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
#       afterstate train --algo as-sac --env Pendulum-v1 --steps 20000 --seed 0 \
#       --run-dir s3://your-bucket/afterstate/as-sac-s0   # mirrored at every checkpoint: outlives `ray down`
#   ray attach deploy/ray-aws.yaml             # a shell in the head container
#   ray down deploy/ray-aws.yaml               # terminate every node
#
# Before the first `ray up`: build both image variants and push them to a registry the nodes
# can pull from (replace the two `image` values below), and have AWS credentials configured
# for boto3 on this machine (never in this file). See deploy/README.md.
#
# Security: Ray has no authentication. Nothing here opens the dashboard (8265), the Ray client
# (10001) or the GCS (6379) to the internet: the dashboard binds to the head's loopback and is
# reached through `ray dashboard` (an SSH tunnel); the security group that Ray creates only
# admits traffic from nodes in the same group, plus SSH (key-only). See deploy/README.md.

cluster_name: afterstate-rl

# Upper bound on worker nodes of all types together (the head is not counted).
max_workers: 10
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  # Terminate idle nodes instead of keeping stopped instances (and their disks) around.
  cache_stopped_nodes: false
  security_group:
    GroupName: afterstate-rl-ray
    # No extra ingress rules. Ray's own rules for a group it creates: all traffic from members
    # of the group, and SSH (22). Never add a rule for 6379, 8265, 10001 or any other Ray port
    # from 0.0.0.0/0 or ::/0. To restrict SSH to your own network too, create a group yourself
    # (SSH from your CIDR only, all traffic from itself) and set `SecurityGroupIds: [sg-...]`
    # in every node_config below; Ray then leaves the rules alone.
    IpPermissions: []

auth:
  # Ray creates and stores the key pair (~/.ssh/ray-autoscaler_*) on first `ray up`.
  ssh_user: ubuntu

# Every node runs its Ray processes inside this container (with --net=host). Image tags are
# pinned; `latest` would let the nodes of one cluster drift apart.
docker:
  image: ghcr.io/your-org/afterstate-rl:0.1.0-cpu
  container_name: afterstate_ray
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536
    # Run folders and data sets outlive the container on the node's disk (created by
    # initialization_commands below, owned by the ssh user = the image's uid 1000).
    - -v /home/ubuntu/afterstate-runs:/app/runs
    - -v /home/ubuntu/afterstate-data:/app/data
    # The local copy of a run whose --run-dir is a store URI (s3://...): on the node's disk too.
    - -e AFTERSTATE_STAGING=/app/runs/.staging

head_node_type: head.cpu

available_node_types:
  head.cpu:
    # The head runs the GCS, the dashboard, the autoscaler and the job drivers (the
    # afterstate Coordinator) with the replay actors and the weight store they pin to their node;
    # learners and env workers go to the worker nodes. Each replay actor (`replay_shards`, 0.25
    # CPU each in Ray's count) keeps a core busy in a large PaintGym run: keep a core of the
    # instance free for each (an m6i.2xlarge has 8 vCPUs).
    resources: {"CPU": 2}
    node_config:
      InstanceType: m6i.2xlarge
      # The driver on the head mirrors `--run-dir s3://bucket/prefix` runs to S3: give the head an
      # instance profile allowed s3:ListBucket, GetObject, PutObject and DeleteObject on that
      # bucket (credentials come from the role, never from this file or the run folder).
      # IamInstanceProfile: {Name: afterstate-rl-runs}
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 200
            VolumeType: gp3
  worker.cpu:
    min_workers: 0
    max_workers: 8
    # CPU and memory are detected from the instance type.
    resources: {}
    node_config:
      InstanceType: c6i.4xlarge
      InstanceMarketOptions:
        MarketType: spot
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
            VolumeType: gp3
  worker.gpu:
    # Where the learners go when they ask for a GPU (`--set policy_learner_gpus=1`,
    # `model_learner_gpus=0.5`, ...; deploy/README.md, "Learners on GPUs"). Env workers ask for no
    # GPU, and Ray keeps such actors off GPU nodes while CPU nodes have room. Raise max_workers
    # for more concurrent GPU runs (one GPU per g5.xlarge, shared by fractional requests); set
    # min_workers: 1 to keep one up, since a GPU node boots in minutes and a run waits only
    # seconds for the resources it asks for.
    min_workers: 0
    max_workers: 2
    # Stated rather than detected from the instance type, so this file says what a learner can
    # count on: a g5.xlarge has 4 vCPUs and one NVIDIA A10G (24 GB). Keep in step with InstanceType.
    resources: {"CPU": 4, "GPU": 1}
    node_config:
      InstanceType: g5.xlarge
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 150
            VolumeType: gp3
    docker:
      # The CUDA build of the same Dockerfile (--build-arg TORCH_VARIANT=cuda).
      worker_image: ghcr.io/your-org/afterstate-rl:0.1.0-cuda
      worker_run_options:
        - --gpus all

# The repository, synced to every node (into the container's home, /home/afterstate) and
# installed over the image's copy by setup_commands, so a cluster runs the checked-out code
# without rebuilding the image. The local path is relative to where `ray up` runs: the repo root.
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

# On the host, before the container starts.
initialization_commands:
  - mkdir -p /home/ubuntu/afterstate-runs /home/ubuntu/afterstate-data

# Inside the container, on every node.
setup_commands:
  - pip install --no-deps -e ~/afterstate-rl

# The autoscaler on the head drives EC2 through boto3.
head_setup_commands:
  - pip install 'boto3>=1.34'
worker_setup_commands: []

head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml
    --dashboard-host=127.0.0.1 --dashboard-port=8265
    --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
    --disable-usage-stats
