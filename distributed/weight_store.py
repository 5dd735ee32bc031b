"""The WeightStore actor and a consumer's Subscription to it.

A publisher hands the store a CPU state dict with a version (the publisher's update count); the
store `ray.put`s it once (so the store, which outlives learner restarts, owns the object) and
consumers receive the ref and fetch it only when the version is newer than theirs. The store also
keeps each learner's newest full state, on disk too, for restarts and a resumed driver."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import ray
import torch

from afterstate_rl.distributed.actor_common import LEARNER_STATE_DIR, WEIGHT_POLL_S, learner_state_path, was_reconstructed
from afterstate_rl.run.checkpoint import write_torch_file


@ray.remote(num_cpus=0)
class WeightStore:
    """Latest version of each named state dict, as an object-store ref owned by this actor.

    A learner's full state (`<role>_state`) is also written to the run folder (the store lives on
    the driver's node), so a killed driver's `--resume` loses at most one publication interval
    of learner updates, not everything since the last checkpoint."""

    def __init__(self, run_dir: str | None = None) -> None:
        self._items: dict[str, tuple[int, ray.ObjectRef]] = {}
        self.run_dir = run_dir
        self.restored: dict[str, int] = {}  # after a restart: the learner states read back, name -> version
        self.write_error: tuple[str, str] | None = None  # (path, reason) of the first learner state it could not write
        if run_dir is not None and was_reconstructed():  # the store itself was restarted: what learners had published
            for path in sorted((Path(run_dir) / LEARNER_STATE_DIR).glob("*.pt")):
                state = torch.load(path, map_location="cpu", weights_only=True)
                role = path.stem
                self._items[f"{role}_state"] = (int(state["counters"][f"{role}_updates"]), ray.put(state))
                self.restored[f"{role}_state"] = self._items[f"{role}_state"][0]

    def stats(self) -> dict[str, Any]:
        return {"pid": os.getpid(), "restored": dict(self.restored), "versions": {name: v for name, (v, _) in self._items.items()},
                "write_error": self.write_error}

    def publish(self, name: str, version: int, state: dict) -> None:
        if name not in self._items or version > self._items[name][0]:
            self._items[name] = (version, ray.put(state))
            if self.run_dir is not None and name.endswith("_state"):
                path = learner_state_path(self.run_dir, name.removesuffix("_state"))
                try:  # whole or absent, never half written; a failure is the driver's to report (stats), not a lost log line
                    path.parent.mkdir(exist_ok=True)
                    write_torch_file(state, path)
                except OSError as exc:
                    self.write_error = (exc.filename or str(path), exc.strerror or str(exc))

    def get(self, name: str, have: int = -1) -> tuple[int, list[ray.ObjectRef]] | None:
        """(version, [ref]) if newer than `have`, else None. The ref is wrapped in a list so Ray
        hands over the reference instead of resolving it."""
        item = self._items.get(name)
        if item is None or item[0] <= have:
            return None
        return item[0], [item[1]]


class Subscription:
    """A consumer's view of one name in the WeightStore: asks at most every WEIGHT_POLL_S (unless
    forced) and returns a state dict only when a newer version than the one it holds was published."""

    def __init__(self, store: Any, name: str) -> None:
        self.store, self.name = store, name
        self.version = -1
        self._last_poll = -float("inf")

    def newer(self, force: bool = False) -> dict | None:
        if not force and self.version >= 0 and time.monotonic() - self._last_poll < WEIGHT_POLL_S:
            return None
        self._last_poll = time.monotonic()
        found = ray.get(self.store.get.remote(self.name, self.version))
        if found is None:
            return None
        self.version, (ref,) = found
        return ray.get(ref)
