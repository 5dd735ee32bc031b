# syntax=docker/dockerfile:1
#
# afterstate-rl runtime image: the package, Ray and PyTorch on a slim Python base.
# One image serves every role: the compose head/worker/train services (docker-compose.yml), the
# `ray up` clusters (deploy/ray-aws.yaml) and plain `docker run`.
#
# Build from the repository root (the build context is `.`, filtered by .dockerignore):
#
#   CPU (default)  docker build -f deploy/Dockerfile -t afterstate-rl:0.1.0-cpu .
#   CUDA           docker build -f deploy/Dockerfile --build-arg TORCH_VARIANT=cuda \
#                      -t afterstate-rl:0.1.0-cuda .
#
# TORCH_VARIANT selects the PyTorch build:
#   cpu    the CPU-only wheel from the PyTorch index (small; no CUDA libraries)
#   cuda   the default PyPI wheel, which for torch 2.13.0 on Linux x86_64 is built against
#          CUDA 13.0 and pulls the CUDA runtime libraries as pip packages (the host needs an
#          NVIDIA driver new enough for CUDA 13 and the NVIDIA container toolkit: `--gpus all`)
#   cuXYZ  a specific CUDA build from the PyTorch index, e.g. cu126 or cu128 for older
#          drivers; check the PyTorch install matrix for the tags published for TORCH_VERSION
# The base image needs no CUDA toolkit in any case: the wheels bundle what they need.
#
# The base is pinned by tag. For byte-for-byte reproducible builds also pin the digest:
#   FROM python:3.11.7-slim-bookworm@sha256:<digest from `docker buildx imagetools inspect`>
FROM python:3.11.7-slim-bookworm

ARG TORCH_VARIANT=cpu
ARG TORCH_VERSION=2.13.0
# Keep Ray on the head, the workers and the machine that runs `ray up` / `ray job submit`
# at one version.
ARG RAY_VERSION=2.61.0
# uid 1000 matches the default login user of most cloud images (ubuntu, ec2-user), so the
# files that `ray up` bind-mounts into the container are readable without sudo.
ARG APP_UID=1000
ARG APP_GID=1000

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    HOME=/home/afterstate \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    RAY_USAGE_STATS_ENABLED=0 \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility,graphics

# Runtime libraries only:
#   libegl1 libgl1 libopengl0 libgl1-mesa-dri  headless MuJoCo rendering through EGL
#     (Mesa's software rasteriser on CPU nodes; on GPU nodes the NVIDIA container toolkit
#     injects the driver's EGL library)
#   openssh-client rsync  used by the Ray autoscaler inside the head container (`ray up`
#     with `docker:`) to reach and sync the worker nodes
# Versions come from the pinned Debian release (bookworm); pinning each package's exact
# version would break the build on every Debian point release.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libegl1 libgl1 libopengl0 libgl1-mesa-dri \
        openssh-client rsync \
    && rm -rf /var/lib/apt/lists/*

# A non-root user that owns its virtual environment, so `ray up` setup commands can
# `pip install -e` a synced checkout without root.
RUN groupadd --gid "${APP_GID}" afterstate \
    && useradd --uid "${APP_UID}" --gid "${APP_GID}" --create-home --shell /bin/bash afterstate \
    && python -m venv /opt/venv \
    && mkdir -p /app/runs /app/data /tmp/afterstate-src \
    && chown -R afterstate:afterstate /opt/venv /app /tmp/afterstate-src

# Numeric, so that runtimes enforcing "run as non-root" can verify it.
USER ${APP_UID}:${APP_GID}

# PyTorch first (its own layer: large and rarely changing), from the index that matches the
# variant; `pip install .` below then finds `torch>=2.4` already satisfied.
RUN set -eu; \
    case "${TORCH_VARIANT}" in \
        cpu)  index="https://download.pytorch.org/whl/cpu" ;; \
        cuda) index="https://pypi.org/simple" ;; \
        cu[0-9]*) index="https://download.pytorch.org/whl/${TORCH_VARIANT}" ;; \
        *) echo "unknown TORCH_VARIANT=${TORCH_VARIANT} (cpu, cuda or cuXYZ)" >&2; exit 2 ;; \
    esac; \
    pip install --index-url "${index}" "torch==${TORCH_VERSION}"

# The package itself. The sources are copied to a scratch folder, installed with
# `pip install .` and removed: the image's working directory /app holds only configs/,
# runs/ and data/, so no copy of the repository root ever lands on a worker's sys.path
# (DESIGN.md: always import `afterstate_rl.…`, never the bare top-level folders).
COPY --chown=${APP_UID}:${APP_GID} . /tmp/afterstate-src
WORKDIR /tmp/afterstate-src
RUN pip install . "ray[default]==${RAY_VERSION}" \
    && mkdir -p /app/configs \
    && if [ -d configs ]; then cp -r configs/. /app/configs/; fi \
    && afterstate --help > /dev/null \
    && rm -rf /tmp/afterstate-src
WORKDIR /app

# Ray: GCS 6379, dashboard / job API 8265, client 10001. Publish none of them to a public
# interface: see deploy/README.md, "Security".
EXPOSE 6379 8265 10001

CMD ["afterstate", "--help"]
