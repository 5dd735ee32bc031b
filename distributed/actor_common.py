"""What every actor of the Ray runtime shares: polling periods and back-pressure, the busy/blocked
clock, peers by name, CPU copies of states, where a learner's newest full state is kept."""

from __future__ import annotations

import warnings
import time
from pathlib import Path
from typing import Any

import ray
import torch



MAX_INFLIGHT = 2  # outstanding calls per producer or consumer: back-pressure, not a full object store
WEIGHT_POLL_S = 0.2  # consumers ask the WeightStore for a newer version at most this often
MODEL_WAIT_S = 0.002  # polling period while the policy learner waits for a fresh enough model
POLL_EMPTY_S = 0.05  # polling period while a policy learner waits for imagined rows, or a data model for replay rows


def was_reconstructed() -> bool:
    with warnings.catch_warnings():  # Ray's own property reads a deprecated attribute of its own and warns each actor's log
        warnings.simplefilter("ignore", DeprecationWarning)
        return ray.get_runtime_context().was_current_actor_reconstructed


def to_cpu(state: Any) -> Any:
    """A state dict (nested dicts, lists, tensors) with every tensor on the CPU: weights travel as CPU state dicts."""
    if isinstance(state, torch.Tensor):
        # A copy, also of CPU tensors (.cpu() would return the live tensor): Ray serialises a
        # return value after the call, when the learner's thread may be updating it.
        return state.detach().to("cpu", copy=True)
    if isinstance(state, dict):
        return {k: to_cpu(v) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(to_cpu(v) for v in state)
    return state


class Clock:
    """Busy and blocked seconds of an actor since it started, for the busy/blocked fractions."""

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.busy = 0.0
        self.blocked = 0.0

    def fractions(self) -> dict[str, float]:
        wall = max(time.perf_counter() - self.start, 1e-9)
        return {"busy_s": self.busy, "blocked_s": self.blocked, "wall_s": wall,
                "busy_fraction": self.busy / wall, "blocked_fraction": self.blocked / wall}


def peer(actor: Any) -> Any:
    """An actor another actor calls, given as its name (ray.get_actor): a restarted actor looks
    its peers up again, and no handle sits in the object store as a constructor argument that a
    restart could lose. A handle passes through (tests build actors by hand)."""
    return ray.get_actor(actor) if isinstance(actor, str) else actor


LEARNER_STATE_DIR = "learner_state"  # in the run folder: each learner's newest full state, <role>.pt


def learner_state_path(run_dir: str | Path, role: str) -> Path:
    return Path(run_dir) / LEARNER_STATE_DIR / f"{role}.pt"
