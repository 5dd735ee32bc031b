"""Placing the Ray learners on GPUs: which torch device a learner actor uses, and an up-front
check that the cluster can hold every actor's resource request at all.

Ray resources are counts of logical units per node: "CPU" and "GPU" (fractional amounts share a
unit, e.g. GPU 0.5), plus any custom resource a node advertises. `ray.nodes()` reports each
node's totals; an actor needs all of its request on one node.
"""

from __future__ import annotations

import re
import socket
import time
from collections.abc import Callable, Collection, Mapping

import ray
import torch

EPS = 1e-6  # tolerance when comparing fractional resource amounts
POLL_S = 0.5  # seconds between two looks at the cluster while waiting for nodes

WORKER_CPUS = REPLAY_CPUS = 0.25  # each env worker's and the replay actor's CPU request

_LEARNER = re.compile(r"\b(model|policy)[ _]learner\b", re.IGNORECASE)
_HOST_PORT = re.compile(r"^(?:ray://)?(?P<host>\[[^\]]+\]|[^:/]+):(?P<port>\d+)$")


class ClusterUnreachableError(ConnectionError):
    """Nothing answers at the Ray address a run was given."""


def check_address(address: str | None, timeout_s: float) -> None:
    """ClusterUnreachableError within `timeout_s` when nothing accepts a connection at a
    `host:port` or `ray://host:port` address (ray.init would retry for minutes); None, "auto"
    and other forms are left to ray.init, which reports them at once."""
    match = _HOST_PORT.match(address or "")
    if match is None:
        return
    host, port = match["host"].strip("[]"), int(match["port"])
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise ClusterUnreachableError(f"no Ray cluster answers at address {address!r} ({type(exc).__name__}: {exc}; waited at most "
                                      f"{timeout_s:g} s, resource_wait_s); start one with `ray start --head`, or check the address") from None
_KEY_SUFFIX = {"CPU": "cpus", "GPU": "gpus"}


class ResourceError(RuntimeError):
    """A learner cannot use the resources it was given, or the cluster cannot hold a request."""


def learner_device(role: str, gpu_ids: list, cuda_available: bool, cuda_count: int) -> str:
    """The torch device for a learner actor, from what Ray assigned it.

    role: "model" or "policy" (names the config key `<role>_learner_gpus` in errors).
    gpu_ids: `ray.get_gpu_ids()` inside the actor; empty when the actor asked for no GPU.
    cuda_available, cuda_count: `torch.cuda.is_available()`, `torch.cuda.device_count()` there.

    Returns "cpu" without GPU ids, else "cuda:0": Ray sets CUDA_VISIBLE_DEVICES to the assigned
    GPUs, so the first visible device is the actor's. Raises ResourceError when Ray assigned GPUs
    but torch in this process cannot use CUDA.
    """
    if not gpu_ids:
        return "cpu"
    if cuda_available and cuda_count >= 1:
        return "cuda:0"
    if torch.version.cuda is None:
        why = f"torch {torch.__version__} here is a CPU-only build (torch.version.cuda is None)"
    else:
        why = (f"torch {torch.__version__} here (CUDA {torch.version.cuda}) sees no usable GPU "
               f"(torch.cuda.is_available() is {cuda_available}, device_count() is {cuda_count}: "
               "no NVIDIA driver, or the container was started without --gpus)")
    raise ResourceError(
        f"the {role} learner was assigned GPU(s) {list(gpu_ids)} by Ray on node "
        f"{socket.gethostname()}, but {why}. Install a CUDA build of torch on that node (the image "
        f"built with --build-arg TORCH_VARIANT=cuda), or set {role}_learner_gpus=0 to keep the "
        f"{role} learner on CPU."
    )


def current_learner_device(role: str) -> str:
    """`learner_device` for the calling Ray actor; call it inside the actor (e.g. in __init__)."""
    return learner_device(role, ray.get_gpu_ids(), torch.cuda.is_available(), torch.cuda.device_count())


def placement_bundles(requests: Mapping[str, Mapping[str, float]], driver: Mapping[str, float],
                      on_driver_node: Collection[str]) -> tuple[list[dict[str, float]], dict[str, int]]:
    """A placement group's bundles for one Ray-runtime run, and each actor's bundle index.

    requests: actor name -> its request (actor_table.actor_requests). Bundle 0 holds the driver's
    own request (`driver`) and the actors named in `on_driver_node`, which must share its node;
    every other actor with a nonzero request gets a bundle of its own; actors asking for nothing
    are placed in bundle 0. A run placed in the group this describes either gets every actor's
    resources at once or waits for them.
    """
    first = {r: float(a) for r, a in driver.items() if float(a)}
    index: dict[str, int] = {}
    bundles: list[dict[str, float]] = [first]
    for name, req in requests.items():
        wanted = {r: float(a) for r, a in req.items() if float(a)}
        if name in on_driver_node or not wanted:
            for r, a in wanted.items():
                first[r] = first.get(r, 0.0) + a
            index[name] = 0
        else:
            index[name] = len(bundles)
            bundles.append(wanted)
    if not first:
        first["CPU"] = REPLAY_CPUS  # a bundle may not be empty
    return bundles, index


def check_resources(
    requests: Mapping[str, Mapping[str, float]],
    timeout_s: float = 10.0,
    nodes: Callable[[], list[dict]] | None = None,
) -> None:
    """Raise ResourceError unless the alive nodes can hold every request.

    requests: actor description ("policy learner", "env worker 0", ...) -> its Ray resource
        request in resource units, e.g. {"CPU": 0.5, "GPU": 1}; zero amounts are ignored.
    timeout_s: seconds to keep looking (every 0.5 s) while the check fails, for an autoscaling
        cluster that is adding nodes; 0 checks once.
    nodes: returns the node list in `ray.nodes()`'s format (the default; needs Ray initialised).

    Checks (a) each request fits on one alive node, and (b) per resource, the sum of all requests
    fits the alive nodes' total. It checks totals, not what is free right now.
    """
    list_nodes = nodes or ray.nodes
    wanted = {actor: {r: float(a) for r, a in req.items() if float(a) != 0.0} for actor, req in requests.items()}
    for actor, req in wanted.items():
        for resource, amount in req.items():
            if amount < 0:
                raise ValueError(f"{actor}: negative request {resource}={amount}")
    deadline = time.monotonic() + timeout_s
    while True:
        problems = _problems(wanted, [n.get("Resources", {}) for n in list_nodes() if n.get("Alive")])
        if not problems:
            return
        left = deadline - time.monotonic()
        if left <= 0:
            raise ResourceError(f"the Ray cluster cannot hold the requested actors (waited {timeout_s:g} s "
                                "for nodes): " + "; ".join(problems))
        time.sleep(min(POLL_S, left))


def _problems(wanted: dict[str, dict[str, float]], nodes: list[Mapping[str, float]]) -> list[str]:
    problems = []
    total: dict[str, float] = {}
    for node in nodes:
        for resource, amount in node.items():
            total[resource] = total.get(resource, 0.0) + amount
    # (a) every request on a single node
    for actor, req in wanted.items():
        if not req or any(_fits(req, node) for node in nodes):
            continue
        too_big = [r for r in req if req[r] > max((n.get(r, 0.0) for n in nodes), default=0.0) + EPS]
        if too_big:
            msgs = [f"{actor} asks for {r} {req[r]:g} but the largest node has "
                    f"{max((n.get(r, 0.0) for n in nodes), default=0.0):g} (cluster total {total.get(r, 0.0):g})"
                    f"{_hint(actor, r)}" for r in too_big]
        else:  # each resource exists somewhere, but never all together on one node
            best = min(nodes, key=lambda n: sum(req[r] > n.get(r, 0.0) + EPS for r in req))
            short = ", ".join(f"{r} {best.get(r, 0.0):g} of {req[r]:g}{_hint(actor, r)}"
                              for r in req if req[r] > best.get(r, 0.0) + EPS)
            msgs = [f"{actor} asks for {_fmt(req)} on one node but no node has it all; the closest has {short}"]
        problems.extend(msgs)
    # (b) all requests together against the cluster total
    for resource in sorted({r for req in wanted.values() for r in req}):
        users = sorted(((req[resource], a) for a, req in wanted.items() if resource in req), reverse=True)
        asked = sum(amount for amount, _ in users)
        if asked > total.get(resource, 0.0) + EPS:
            parts = ", ".join(f"{a} {amount:g}{_hint(a, resource)}" for amount, a in users[:8])
            more = f", and {len(users) - 8} more" if len(users) > 8 else ""
            problems.append(f"all actors together ask for {resource} {asked:g} ({parts}{more}) but the cluster "
                            f"has {total.get(resource, 0.0):g}")
    return problems


def _fits(req: Mapping[str, float], node: Mapping[str, float]) -> bool:
    return all(amount <= node.get(r, 0.0) + EPS for r, amount in req.items())


def _hint(actor: str, resource: str) -> str:
    """" (set by policy_learner_gpus)" for a learner's CPU or GPU, else ""."""
    m = _LEARNER.search(actor)
    if m and resource in _KEY_SUFFIX:
        return f" (set by {m.group(1).lower()}_learner_{_KEY_SUFFIX[resource]})"
    return ""


def _fmt(req: Mapping[str, float]) -> str:
    return ", ".join(f"{r} {a:g}" for r, a in req.items())
