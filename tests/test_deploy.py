"""Deployment files: docker-compose.yml, deploy/Dockerfile, the `ray up` YAMLs, the
seed-sweep helper, and a real two-node Ray cluster on this machine without Docker.

The static checks validate each file with the schema its own tool uses (Ray's autoscaler
schema and validator, the Compose Specification schema) and pin the security properties:
no Ray port is reachable from the internet, nothing secret is stored.

The cluster checks start a head and a worker node with the `ray start` commands of
deploy/ray-local.yaml (the compose services run the same `ray start --head` / `--address`
pair, with container-specific flags), moved to free loopback ports and with token
authentication on; they run the compose healthcheck commands against the live nodes, submit
an `afterstate train` job with `ray job submit --working-dir`, run a two-seed sweep through
deploy/submit_sweep.py, and stop exactly the processes they started.
"""

from __future__ import annotations

import copy
import importlib.util
import ipaddress
import json
import os
import re
import secrets
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
import urllib.error
import urllib.request
from pathlib import Path

import jsonschema
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
COMPOSE_FILE = REPO / "docker-compose.yml"
DOCKERFILE = DEPLOY / "Dockerfile"
RAY_AWS = DEPLOY / "ray-aws.yaml"
RAY_LOCAL = DEPLOY / "ray-local.yaml"
SWEEP = DEPLOY / "submit_sweep.py"
COMPOSE_SCHEMA = Path(__file__).resolve().parent / "data" / "compose-spec.json"

PUBLIC_NETS = ("0.0.0.0/0", "::/0")


# ---------------------------------------------------------------------------------------
# helpers


def _load_yaml(path: Path) -> dict:
    with open(path) as f:
        return yaml.safe_load(f)


_VAR = re.compile(
    r"\$\$|\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-?+])(?P<arg>[^}]*))?\}"
    r"|\$(?P<bare>[A-Za-z_][A-Za-z0-9_]*)"
)


def _interpolate(value, env: dict):
    """Compose-style ${VAR}, ${VAR:-default}, ${VAR-default}, ${VAR:?err}, $$ on all strings."""
    if isinstance(value, dict):
        return {k: _interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [_interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name = m.group("name") or m.group("bare")
        op, arg = m.group("op"), m.group("arg") or ""
        val = env.get(name)
        unset_or_empty = val is None or val == ""
        if op in (":-", "-"):
            return arg if (unset_or_empty if op == ":-" else val is None) else val
        if op in (":?", "?"):
            if unset_or_empty if op == ":?" else val is None:
                raise ValueError(f"required variable {name} is not set: {arg}")
            return val
        if op in (":+", "+"):
            return "" if (unset_or_empty if op == ":+" else val is None) else arg
        return val or ""

    return _VAR.sub(sub, value)


def _compose(env: dict | None = None) -> dict:
    """docker-compose.yml as `docker compose config` would see it with these variables."""
    return _interpolate(_load_yaml(COMPOSE_FILE), env or {})


def _size_bytes(text) -> int:
    """Compose byte values: 2gb, 512m, 1000000 ..."""
    if isinstance(text, int):
        return text
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([kmg]?)b?", str(text).strip().lower())
    assert m, f"not a byte value: {text!r}"
    return int(float(m.group(1)) * {"": 1, "k": 2**10, "m": 2**20, "g": 2**30}[m.group(2)])


def _dockerfile_instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    out, buf = [], ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not buf and (not line or line.startswith("#")):
            continue
        if buf and line.startswith("#"):
            continue  # comment lines inside a continued instruction
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        buf += line
        instr, _, args = buf.strip().partition(" ")
        out.append((instr.upper(), args.strip()))
        buf = ""
    assert not buf, "dangling line continuation at the end of the Dockerfile"
    return out


def _ray_start_option_names() -> set[str]:
    from ray.scripts.scripts import start

    return {opt for param in start.params for opt in getattr(param, "opts", [])}


def _ray_start_commands(commands: list[str]) -> list[list[str]]:
    """The argv of every `ray start ...` in a list of shell command lines."""
    found = []
    for command in commands:
        for part in re.split(r"[;&|]+", command):
            argv = shlex.split(part)
            if argv[:2] == ["ray", "start"]:
                found.append(argv)
    return found


def _image_is_pinned(image: str) -> bool:
    if "@sha256:" in image:
        return True
    name, _, tag = image.rpartition("/")[2].partition(":")
    return bool(name) and bool(tag) and tag != "latest"


def _secret_patterns() -> list[re.Pattern]:
    return [
        re.compile(r"-----BEGIN [A-Z ]*PRIVATE KEY-----"),
        re.compile(r"AKIA[0-9A-Z]{16}"),  # AWS access key id
        re.compile(r"aws_secret_access_key", re.I),
        re.compile(r"(?i)\bpassword\s*[:=]"),
        re.compile(r"RAY_AUTH_TOKEN\s*[:=]\s*['\"]?[0-9a-f]{16,}", re.I),
    ]


DEPLOY_FILES = [COMPOSE_FILE, DOCKERFILE, RAY_AWS, RAY_LOCAL, SWEEP, REPO / ".dockerignore"]


# ---------------------------------------------------------------------------------------
# ray up YAMLs


@pytest.mark.parametrize("path", [RAY_AWS, RAY_LOCAL], ids=["aws", "local"])
def test_ray_up_yaml_passes_rays_schema_and_validator(path):
    from ray.autoscaler._private.util import prepare_config, validate_config

    config = _load_yaml(path)
    schema_path = Path(importlib.util.find_spec("ray.autoscaler").origin).parent / "ray-schema.json"
    schema = json.loads(schema_path.read_text())
    # The file as written, against the schema shipped with Ray ...
    jsonschema.Draft7Validator(schema).validate(config)
    # ... and as `ray up` sees it: merged with the provider's defaults, then validated.
    prepared = prepare_config(copy.deepcopy(config))
    validate_config(prepared)

    # The validator is not a no-op: an unknown node-type key is rejected.
    if "available_node_types" in config:
        broken = copy.deepcopy(config)
        next(iter(broken["available_node_types"].values()))["min_worker"] = 1
        with pytest.raises(jsonschema.ValidationError):
            validate_config(prepare_config(broken))


def _prepared(path):
    from ray.autoscaler._private.util import prepare_config

    return prepare_config(_load_yaml(path))


@pytest.mark.parametrize("path", [RAY_AWS, RAY_LOCAL], ids=["aws", "local"])
def test_ray_up_yaml_keeps_dashboard_and_client_off_public_interfaces(path):
    config = _prepared(path)  # includes anything the provider defaults would add
    head = _ray_start_commands(config["head_start_ray_commands"])
    workers = _ray_start_commands(config["worker_start_ray_commands"])
    assert len(head) == 1 and len(workers) == 1
    (head_argv,) = head
    assert "--head" in head_argv
    assert "--dashboard-host=127.0.0.1" in head_argv, head_argv
    assert "--port=6379" in head_argv
    assert "--dashboard-port=8265" in head_argv
    for argv in head + workers:
        assert not any("0.0.0.0" in a for a in argv), argv
        assert "--disable-usage-stats" in argv
    (worker_argv,) = workers
    assert "--address=$RAY_HEAD_IP:6379" in worker_argv
    # Every flag exists in this Ray's `ray start`.
    known = _ray_start_option_names()
    for argv in head + workers:
        for arg in argv[2:]:
            if arg.startswith("--"):
                assert arg.split("=", 1)[0] in known, f"unknown ray start flag {arg}"


def test_ray_aws_node_types_autoscaling_and_image():
    config = _load_yaml(RAY_AWS)
    assert config["provider"]["type"] == "aws"
    types = config["available_node_types"]
    head = types[config["head_node_type"]]
    gpu_families = ("g", "p")

    def family(node_type):
        return node_type["node_config"]["InstanceType"].split(".")[0]

    assert not family(head).startswith(gpu_families), "the head is a CPU node"
    workers = {name: t for name, t in types.items() if name != config["head_node_type"]}
    cpu = [t for t in workers.values() if not family(t).startswith(gpu_families)]
    gpu = [t for t in workers.values() if family(t).startswith(gpu_families)]
    assert cpu and gpu, "needs a CPU and a GPU worker type"
    total_min = 0
    for t in workers.values():
        assert 0 <= t["min_workers"] <= t["max_workers"] <= config["max_workers"]
        total_min += t["min_workers"]
    assert total_min <= config["max_workers"]
    assert sum(t["max_workers"] for t in workers.values()) >= config["max_workers"]

    docker = config["docker"]
    images = [docker["image"]] + [t["docker"]["worker_image"] for t in gpu]
    for image in images:
        assert _image_is_pinned(image), image
    for t in gpu:
        assert "cuda" in t["docker"]["worker_image"]
        assert any("--gpus" in o for o in t["docker"]["worker_run_options"])

    # The repo is synced and installed over the image's copy.
    mounts = config["file_mounts"]
    assert "." in mounts.values()
    (remote,) = [r for r, local in mounts.items() if local == "."]
    assert any(
        "pip install" in c and "-e" in shlex.split(c) and remote in c
        for c in config["setup_commands"]
    ), config["setup_commands"]
    assert any("boto3" in c for c in config["head_setup_commands"])


def test_ray_aws_security_group_opens_nothing_to_the_internet():
    config = _load_yaml(RAY_AWS)
    group = config["provider"].get("security_group", {})
    for rule in group.get("IpPermissions", []):
        cidrs = [r["CidrIp"] for r in rule.get("IpRanges", [])]
        cidrs += [r["CidrIpv6"] for r in rule.get("Ipv6Ranges", [])]
        for cidr in cidrs:
            net = ipaddress.ip_network(cidr, strict=False)
            assert cidr not in PUBLIC_NETS and net.is_private, f"public ingress {rule}"
    # No node type bypasses this with a hand-made group that is not documented here.
    for t in config["available_node_types"].values():
        assert "SecurityGroupIds" not in t["node_config"]
        assert "NetworkInterfaces" not in t["node_config"]


def test_ray_local_hosts_auth_and_counts():
    config = _load_yaml(RAY_LOCAL)
    provider = config["provider"]
    assert provider["type"] == "local"
    hosts = [provider["head_ip"], *provider["worker_ips"]]
    assert len(set(hosts)) == len(hosts), "head and workers are distinct machines"
    for host in hosts:
        assert ipaddress.ip_address(host).is_private, f"{host} should be a private address"
    assert config["max_workers"] == len(provider["worker_ips"])
    (node_type,) = _prepared(RAY_LOCAL)["available_node_types"].values()
    assert node_type["min_workers"] == node_type["max_workers"] == len(provider["worker_ips"])
    auth = config["auth"]
    assert auth["ssh_user"]
    key = auth["ssh_private_key"]
    assert key.startswith(("~/", "/")) and "\n" not in key, "a path, not key material"
    assert "docker" not in config or not config["docker"], "bare machines, no container"
    mounts = config["file_mounts"]
    (remote,) = [r for r, local in mounts.items() if local == "."]
    assert any("pip install -e" in c and remote in c for c in config["setup_commands"])


@pytest.mark.parametrize("path", DEPLOY_FILES, ids=lambda p: p.name)
def test_deploy_files_hold_no_secrets(path):
    text = path.read_text()
    for pattern in _secret_patterns():
        assert not pattern.search(text), f"{path.name} matches {pattern.pattern}"


# ---------------------------------------------------------------------------------------
# docker-compose.yml


def test_compose_file_matches_the_compose_specification():
    schema = json.loads(COMPOSE_SCHEMA.read_text())
    validator = jsonschema.Draft7Validator(schema)
    for env in ({}, {"RAY_SHM_SIZE": "8gb", "RAY_WORKER_NUM_CPUS": "4", "TORCH_VARIANT": "cuda"}):
        errors = sorted(validator.iter_errors(_compose(env)), key=lambda e: list(e.path))
        assert not errors, "\n".join(f"{list(e.path)}: {e.message}" for e in errors)
    # The schema is strict enough to catch a misspelt key.
    broken = _compose()
    broken["services"]["worker"]["depend_on"] = ["head"]
    assert not validator.is_valid(broken)


def test_compose_head_worker_train_services():
    compose = _compose()
    services = compose["services"]
    assert {"head", "worker"} <= set(services)

    for name in ("head", "worker"):
        svc = services[name]
        assert svc["build"]["context"] == "."
        assert svc["build"]["dockerfile"] == "deploy/Dockerfile"
        assert svc["build"]["args"]["TORCH_VARIANT"] == "cpu"
        assert _image_is_pinned(svc["image"])
        assert svc["command"][-1] == "--block"
        # The object store must fit into /dev/shm.
        store = [a for a in svc["command"] if a.startswith("--object-store-memory=")]
        assert len(store) == 1
        assert _size_bytes(svc["shm_size"]) > int(store[0].split("=", 1)[1])
        mounts = {v.split(":")[0]: v.split(":")[1] for v in svc["volumes"]}
        assert mounts["runs"] == "/app/runs" and mounts["data"] == "/app/data"
        assert "privileged" not in svc

    head, worker = services["head"], services["worker"]
    assert head["command"][:3] == ["ray", "start", "--head"]
    assert "--port=6379" in head["command"]
    assert "--dashboard-host=0.0.0.0" in head["command"]  # inside the container only ...
    assert head["ports"] == ["127.0.0.1:8265:8265"]  # ... the host side is loopback
    assert head["healthcheck"]["test"][0] in ("CMD", "CMD-SHELL")

    assert worker["command"][:3] == ["ray", "start", "--address=head:6379"]
    assert worker["depends_on"] == {"head": {"condition": "service_healthy"}}
    for key in ("container_name", "ports", "hostname"):
        assert key not in worker, f"worker.{key} would break --scale worker=N"

    # Only loopback host ports anywhere.
    for name, svc in services.items():
        for port in svc.get("ports", []):
            assert isinstance(port, str) and port.startswith("127.0.0.1:"), (name, port)

    # Token authentication is passed through from the host's shell, never stored here.
    for name, svc in services.items():
        env = svc.get("environment", {})
        assert isinstance(env, dict), name
        assert env.get("RAY_AUTH_TOKEN", None) is None, f"{name}: a literal token"
        assert "RAY_AUTH_TOKEN" in env and "RAY_AUTH_MODE" in env, name

    # Named volumes are declared at the top level.
    assert {"runs", "data"} <= set(compose["volumes"])

    # One line runs a training job: `docker compose run --rm train [afterstate train ...]`.
    train = services["train"]
    assert train["profiles"] == ["train"]
    assert train["entrypoint"][:3] == ["ray", "job", "submit"]
    assert "--address=http://head:8265" in train["entrypoint"]
    assert train["entrypoint"][-1] == "--"
    assert train["command"][:2] == ["afterstate", "train"]
    assert train["depends_on"]["head"]["condition"] == "service_healthy"
    assert "ports" not in train


def test_compose_ray_start_flags_exist():
    known = _ray_start_option_names()
    for name in ("head", "worker"):
        argv = _compose()["services"][name]["command"]
        for arg in argv[2:]:
            if arg.startswith("--"):
                assert arg.split("=", 1)[0] in known, f"{name}: unknown flag {arg}"


# ---------------------------------------------------------------------------------------
# deploy/Dockerfile, .dockerignore, .rayignore


def test_dockerfile_base_user_install_and_variants():
    instructions = _dockerfile_instructions(DOCKERFILE)
    froms = [args for instr, args in instructions if instr == "FROM"]
    assert froms, "no FROM"
    for base in froms:
        image = base.split()[0]
        assert "$" not in image, "the base image is spelled out, not an ARG"
        assert _image_is_pinned(image), f"base image {image} is not pinned"
    assert froms[-1].startswith("python:3.11")

    args = dict(
        (a.split("=", 1) + [""])[:2] for instr, a in instructions if instr == "ARG"
    )
    users = [_interpolate(a, args) for instr, a in instructions if instr == "USER"]
    assert users, "no USER: the image would run as root"
    user = users[-1].split(":")[0]
    assert user and user not in ("root", "0"), users[-1]
    assert not user.isdigit() or int(user) >= 1000, "a regular (non-system) uid"
    assert args.get("TORCH_VARIANT") == "cpu", "CPU build by default"
    runs = " ".join(a for instr, a in instructions if instr == "RUN")
    assert "https://download.pytorch.org/whl/cpu" in runs
    assert "torch==${TORCH_VERSION}" in runs and args.get("TORCH_VERSION") == "2.13.0"
    assert "cuda)" in runs, "a CUDA variant is selectable"
    assert re.search(r"pip install \.(\s|$)", runs), "installs the repo with `pip install .`"
    for lib in ("libegl1", "libgl1"):
        assert lib in runs

    env = " ".join(a for instr, a in instructions if instr == "ENV")
    assert re.search(r"\bMUJOCO_GL=egl\b", env)
    assert "HOME=/home/" in env, "ray up's docker runner reads HOME from the image"
    for instr, a in instructions:
        assert not (instr in ("ENV", "ARG") and re.search(r"(TOKEN|SECRET|PASSWORD|KEY)=", a))
    # One Ray version: the image's, the package's pin, and what deploy/README.md and ray-local.yaml install.
    pinned = re.search(r'"ray\[default\]==([0-9.]+)"', (DOCKERFILE.parents[1] / "pyproject.toml").read_text()).group(1)
    assert args.get("RAY_VERSION") == pinned
    for doc in (DOCKERFILE.parent / "README.md", DOCKERFILE.parent / "ray-local.yaml"):
        assert set(re.findall(r"ray\[default\]==([0-9.]+)", doc.read_text())) == {pinned}, doc
    # The package is installed after switching to the non-root user.
    order = [instr for instr, _ in instructions]
    install = next(i for i, (ins, a) in enumerate(instructions) if "pip install ." in a)
    assert order.index("USER") < install


def test_dockerignore_keeps_local_state_out_of_the_build_context():
    lines = {
        line.strip().rstrip("/")
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    for entry in ("runs", "data", ".venv", ".git"):
        assert entry in lines, entry
    assert "**/__pycache__" in lines or "__pycache__" in lines
    # Files the image build needs stay in the context.
    for needed in ("pyproject.toml", "README.md", "afterstate_rl", "configs", "deploy"):
        assert needed not in lines


def test_rayignore_keeps_package_folders_out_of_job_uploads():
    """What `ray job submit --working-dir .` uploads, walked with Ray's own traversal
    (.gitignore and .rayignore applied): no package folder, since the upload goes first on
    the job's PYTHONPATH and would shadow the installed package."""
    from ray._private.runtime_env.packaging import _dir_travel

    uploaded = []
    _dir_travel(REPO, [], lambda p: uploaded.append(p.relative_to(REPO).as_posix()),
                include_gitignore=True)
    tops = {path.split("/")[0] for path in uploaded}
    for folder in ("afterstate_rl", "envs", "learners", "distributed", "tests", ".venv",
                   ".git", "runs", "data"):
        assert folder not in tops, f"{folder}/ would be uploaded"
    for kept in ("configs", "deploy", "pyproject.toml"):
        assert kept in tops, f"{kept} should be uploaded"


# ---------------------------------------------------------------------------------------
# deploy/submit_sweep.py without a cluster


def _sweep_module():
    spec = importlib.util.spec_from_file_location("submit_sweep", SWEEP)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sweep_seed_parsing_and_entrypoints():
    sweep = _sweep_module()
    assert sweep.parse_seeds("0-3,7, 2") == [0, 1, 2, 3, 7]
    assert sweep.parse_seeds("5") == [5]
    for bad in ("", "3-1", "x", "-1"):
        with pytest.raises(ValueError):
            sweep.parse_seeds(bad)
    eps = sweep.build_entrypoints(
        ["afterstate", "train", "--algo", "as-sac", "--set", "name=a b"], [0, 2], "/app/runs/", "s"
    )
    assert eps[2] == (
        "afterstate train --algo as-sac --set 'name=a b' --seed 2 --run-dir /app/runs/s/seed2"
    )
    assert shlex.split(eps[0])[-4:] == ["--seed", "0", "--run-dir", "/app/runs/s/seed0"]
    for taken in (["--seed", "1"], ["--run-dir=/x"]):
        with pytest.raises(ValueError):
            sweep.build_entrypoints(["afterstate", "train", *taken], [0], "/r", "s")


def test_sweep_dry_run_cli(capsys):
    sweep = _sweep_module()
    rc = sweep.main(
        ["--seeds", "1-2", "--name", "t", "--run-root", "/r", "--dry-run", "--",
         "afterstate", "train", "--algo", "td3", "--env", "Pendulum-v1", "--steps", "10"]
    )
    assert rc == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [
        "seed 1: afterstate train --algo td3 --env Pendulum-v1 --steps 10 --seed 1 --run-dir /r/t/seed1",
        "seed 2: afterstate train --algo td3 --env Pendulum-v1 --steps 10 --seed 2 --run-dir /r/t/seed2",
    ]
    with pytest.raises(SystemExit):
        sweep.main(["--seeds", "0", "--dry-run"])  # no command


# ---------------------------------------------------------------------------------------
# a real two-node cluster (no Docker): the commands of deploy/ray-local.yaml on loopback


def _free_ports(n: int) -> list[int]:
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def _http(url: str, token: str | None = None, timeout: float = 5.0):
    req = urllib.request.Request(url)
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=timeout) as resp:
        body = resp.read()
    return json.loads(body) if body[:1] in (b"{", b"[") else body.decode()


def _wait_for(predicate, timeout: float, what: str, procs=()):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{what}: a ray start process exited with {p.returncode}")
        try:
            if predicate():
                return
        except (OSError, urllib.error.URLError, ValueError):
            pass
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}")


def _local_yaml_start_argv(which: str) -> list[str]:
    """The `ray start` argv that deploy/ray-local.yaml runs, minus what needs `ray up`."""
    config = _load_yaml(RAY_LOCAL)
    (argv,) = _ray_start_commands(config[f"{which}_start_ray_commands"])
    return [a for a in argv if not a.startswith("--autoscaling-config")]


def _group_members(pgid: int) -> list[int]:
    """PIDs whose process group is `pgid` (from /proc; a group id is never reused while
    any member is alive, so these are processes the test started)."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid:  # fields after "pid (comm)": state ppid pgrp ...
            members.append(int(stat.parent.name))
    return members


def _stop(proc: subprocess.Popen, grace: float = 30.0) -> None:
    """SIGTERM the `ray start --block` process we started (it stops the Ray processes it
    launched), then SIGKILL, by pid, anything still left in the process group created for it
    (start_new_session=True, so the group id is that process's pid)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    while (left := _group_members(proc.pid)) and time.monotonic() < deadline:
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.2)


@pytest.fixture(scope="module")
def cluster():
    bin_dir = Path(sys.executable).parent
    ray_bin = bin_dir / "ray"
    if not ray_bin.exists():
        pytest.fail(f"no `ray` next to {sys.executable}")
    # Short: Ray puts unix sockets under it (108-byte path limit).
    root = Path(tempfile.mkdtemp(prefix="asrl-ray-", dir="/tmp"))
    try:
        yield from _run_cluster(root, bin_dir, ray_bin)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _run_cluster(root: Path, bin_dir: Path, ray_bin: Path):
    gcs, dash, client, head_agent, worker_agent = _free_ports(5)
    token = secrets.token_hex(32)
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    (root / "home").mkdir()
    env.update(
        # A private HOME: nothing of the user's (~/.ray/auth_token ...) leaks in or is written.
        HOME=str(root / "home"),
        PATH=f"{bin_dir}{os.pathsep}{env.get('PATH', '')}",
        RAY_USAGE_STATS_ENABLED="0",
        # Token authentication on (Ray 2.61): the job API refuses requests without it.
        RAY_AUTH_MODE="token",
        RAY_AUTH_TOKEN=token,
        PYTHONUNBUFFERED="1",
    )
    # env_slot: a custom resource, one per node, so that `worker_resource=env_slot` puts one env
    # worker on each node.
    test_only = ["--node-ip-address=127.0.0.1", "--num-cpus=1", '--resources={"env_slot": 1}',
                 "--min-worker-port=0", "--max-worker-port=0", "--block"]

    head_argv = [
        {"--port=6379": f"--port={gcs}", "--dashboard-port=8265": f"--dashboard-port={dash}"}
        .get(a, a)
        for a in _local_yaml_start_argv("head")
    ]
    assert f"--port={gcs}" in head_argv and f"--dashboard-port={dash}" in head_argv
    head_argv += [f"--temp-dir={root / 'ray'}", f"--ray-client-server-port={client}",
                  f"--dashboard-agent-listen-port={head_agent}", *test_only]
    worker_argv = [a.replace("$RAY_HEAD_IP:6379", f"127.0.0.1:{gcs}")
                   for a in _local_yaml_start_argv("worker")]
    assert f"--address=127.0.0.1:{gcs}" in worker_argv
    worker_argv += [f"--dashboard-agent-listen-port={worker_agent}", *test_only]

    procs: list[subprocess.Popen] = []
    logs = {"head": root / "head.log", "worker": root / "worker.log"}

    def launch(name, argv):
        with open(logs[name], "wb") as log:
            procs.append(subprocess.Popen(
                [str(ray_bin), *argv[1:]], env=env, cwd=root, stdout=log,
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
            ))

    info = dict(root=root, env=env, token=token, gcs=gcs, dash=dash,
                head_agent=head_agent, worker_agent=worker_agent, ray_bin=ray_bin,
                address=f"http://127.0.0.1:{dash}", logs=logs, t0=time.monotonic())
    try:
        launch("head", head_argv)
        _wait_for(lambda: _http(f"{info['address']}/api/gcs_healthz") is not None, 120,
                  "the head's dashboard", procs)
        launch("worker", worker_argv)
        _wait_for(
            lambda: _http(f"http://127.0.0.1:{worker_agent}/api/local_raylet_healthz") is not None,
            120, "the worker's raylet", procs,
        )
        info["startup_s"] = time.monotonic() - info["t0"]
        yield info
    except BaseException:
        for name, path in logs.items():
            if path.exists():
                sys.stderr.write(f"--- {name} log ---\n{path.read_text()[-4000:]}\n")
        raise
    finally:
        _stop_unfinished_jobs(info)
        for proc in reversed(procs):
            _stop(proc)


def _stop_unfinished_jobs(info: dict) -> None:
    """Ask the job API to stop any job a failed or timed-out test left running."""
    try:
        jobs = _http(f"{info['address']}/api/jobs/", token=info["token"])
    except (OSError, urllib.error.URLError, ValueError):
        return
    for job in jobs:
        if job.get("status") in ("PENDING", "RUNNING") and job.get("submission_id"):
            req = urllib.request.Request(
                f"{info['address']}/api/jobs/{job['submission_id']}/stop", method="POST",
                headers={"Authorization": f"Bearer {info['token']}"},
            )
            try:
                urllib.request.urlopen(req, timeout=10).close()
            except (OSError, urllib.error.URLError):
                pass
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            jobs = _http(f"{info['address']}/api/jobs/", token=info["token"])
        except (OSError, urllib.error.URLError, ValueError):
            return
        if not any(j.get("status") in ("PENDING", "RUNNING") for j in jobs):
            return
        time.sleep(0.5)


def _job_api(cluster, path: str = ""):
    return _http(f"{cluster['address']}/api/jobs/{path}", token=cluster["token"])


@pytest.mark.slow  # a two-node Ray cluster
def test_cluster_has_two_nodes_and_enforces_its_token(cluster):
    # Both nodes registered and alive (through the authenticated state API).
    nodes = _http(f"{cluster['address']}/api/v0/nodes?limit=10", token=cluster["token"])
    alive = [n for n in nodes["data"]["result"]["result"] if n["state"] == "ALIVE"]
    assert len(alive) == 2, alive
    assert sum(1 for n in alive if n["is_head_node"]) == 1
    # The job API refuses a caller without the cluster's token.
    with pytest.raises(urllib.error.HTTPError) as err:
        _http(f"{cluster['address']}/api/jobs/")
    assert err.value.code == 401
    print(f"two nodes up in {cluster['startup_s']:.1f}s")


@pytest.mark.slow  # a two-node Ray cluster
def test_compose_healthchecks_pass_against_live_nodes(cluster):
    """The compose healthcheck commands, with the test's ports, succeed on real nodes."""
    services = _compose()["services"]
    ports = {"head": ("8265", str(cluster["dash"])), "worker": ("52365", str(cluster["worker_agent"]))}
    for name, (port, test_port) in ports.items():
        test = services[name]["healthcheck"]["test"]
        assert test[0] == "CMD" and test[1] == "python"
        argv = [sys.executable] + [a.replace(f":{port}/", f":{test_port}/") for a in test[2:]]
        subprocess.run(argv, check=True, timeout=30, env=cluster["env"])


def _submit_cli(cluster, entrypoint: list[str], timeout: float = 240) -> subprocess.CompletedProcess:
    argv = [str(cluster["ray_bin"]), "job", "submit", "--address", cluster["address"],
            "--working-dir", str(REPO), "--", *entrypoint]
    return subprocess.run(argv, env=cluster["env"], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow  # a two-node Ray cluster
def test_train_job_via_ray_job_submit(cluster):
    run_dir = cluster["root"] / "runs" / "job"
    t0 = time.monotonic()
    result = _submit_cli(cluster, [
        "afterstate", "train", "--algo", "sac", "--env", "Pendulum-v1", "--steps", "300",
        "--seed", "0", "--run-dir", str(run_dir), "--set", "warmup_steps=100",
    ])
    elapsed = time.monotonic() - t0
    output = result.stdout[-6000:] + result.stderr[-3000:]
    assert result.returncode == 0, output
    assert "succeeded" in result.stdout, output
    assert (run_dir / "config.yaml").is_file(), sorted(p.name for p in run_dir.glob("*"))
    assert (run_dir / "metrics.parquet").is_file(), sorted(p.name for p in run_dir.glob("*"))
    print(f"train job took {elapsed:.1f}s")


# Stands in for `afterstate train` in the sweep test: records which afterstate_rl the job
# imported, then waits until every seed of the sweep has started (at most 150 s: generous,
# for a loaded 2-core machine; a passing run waits a second or two).
SWEEP_PROBE = textwrap.dedent(
    """
    import pathlib, sys, time
    import afterstate_rl
    run_dir = pathlib.Path(sys.argv[sys.argv.index("--run-dir") + 1])
    run_dir.mkdir(parents=True)
    (run_dir / "started").write_text(afterstate_rl.__file__)
    deadline = time.time() + 150
    while len(list(run_dir.parent.glob("seed*/started"))) < 2 and time.time() < deadline:
        time.sleep(0.2)
    met = len(list(run_dir.parent.glob("seed*/started"))) >= 2
    (run_dir / "met").write_text(str(met))
    sys.exit(0 if met else 3)
    """
)


@pytest.mark.slow  # a two-node Ray cluster
def test_seed_sweep_spreads_over_both_nodes(cluster):
    """Two seeds, 1 CPU each, on two 1-CPU nodes: they can only run side by side on
    different nodes. Each job waits until the other has started (a rendezvous in the shared
    run root), so the test fails if the sweep does not spread over the cluster."""
    name, run_root = "spread", cluster["root"] / "sweep"
    argv = [sys.executable, str(SWEEP), "--address", cluster["address"], "--seeds", "0-1",
            "--name", name, "--run-root", str(run_root), "--working-dir", str(REPO),
            "--entrypoint-num-cpus", "1", "--wait", "--timeout", "280", "--poll", "0.5",
            "--", "python", "-c", SWEEP_PROBE]
    result = subprocess.run(argv, env=cluster["env"], cwd=REPO, capture_output=True,
                            text=True, timeout=330)
    ids = re.findall(r"submitted seed \d+: (\S+)", result.stdout)
    if result.returncode != 0:
        logs = []
        for job_id in ids:
            try:
                info = _job_api(cluster, job_id)
                text = _job_api(cluster, f"{job_id}/logs").get("logs", "")
                logs.append(f"--- {job_id} {info.get('status')} on {info.get('driver_node_id')}\n"
                            f"{info.get('message')}\n{text[-2000:]}")
            except (OSError, urllib.error.URLError, ValueError) as exc:
                logs.append(f"--- {job_id}: {exc}")
        pytest.fail(result.stdout + result.stderr + "\n".join(logs))
    assert len(ids) == 2, result.stdout
    for seed in (0, 1):
        seed_dir = run_root / name / f"seed{seed}"
        assert (seed_dir / "met").read_text() == "True"
        # The job imported the installed package, not the uploaded copy (.rayignore).
        where = Path((seed_dir / "started").read_text())
        assert "runtime_resources" not in str(where), where
        installed = Path(importlib.util.find_spec("afterstate_rl").origin).resolve().parent
        assert where.resolve().parent == installed, where
    drivers = {_job_api(cluster, job_id)["driver_node_id"] for job_id in ids}
    assert len(drivers) == 2, f"both seeds ran on one node: {drivers}"


@pytest.mark.slow  # a two-node Ray cluster
def test_ray_runtime_job_spans_both_nodes(cluster):
    """The distributed runtime inside a job: `--runtime ray --address auto` joins the
    cluster the job runs on, and the env workers, each needing one unit of the custom
    resource env_slot that each node offers once, land one on each node (about 30 s here)."""
    run_dir = cluster["root"] / "runs" / "ray-runtime"
    result = _submit_cli(cluster, [
        "afterstate", "train", "--algo", "sac", "--env", "Pendulum-v1", "--steps", "300",
        "--seed", "0", "--runtime", "ray", "--address", "auto", "--no-progress",
        "--run-dir", str(run_dir), "--num-workers", "2", "--set", "worker_resource=env_slot", "--set", "warmup_steps=100",
    ], timeout=400)
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-3000:]
    assert (run_dir / "config.yaml").is_file() and (run_dir / "metrics.parquet").is_file()
    (job_id,) = re.findall(r"Job '([^']+)' succeeded", result.stdout)
    job = _job_api(cluster, job_id)
    actors = _http(f"{cluster['address']}/api/v0/actors?limit=1000&detail=true",
                   token=cluster["token"])["data"]["result"]["result"]
    nodes = {a["node_id"] for a in actors
             if a.get("job_id") == job["job_id"] and a.get("class_name") != "JobSupervisor"}
    assert len(nodes) == 2, f"the run's actors used {len(nodes)} node(s)"
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    (placed,) = [e for e in events if e["event"] == "actors placed"]
    assert len(set(placed["worker_nodes"])) == 2, placed
