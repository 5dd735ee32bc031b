"""The one batch type that flows from every replay to every learner."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Union

import numpy as np
import torch

Array = Union[np.ndarray, torch.Tensor]
FIELDS = ("obs", "action", "reward", "next_obs", "terminated")


class BatchError(ValueError):
    pass


@dataclass(frozen=True)
class Batch:
    """Replayed transitions (s, a, r, s₁, d₁), B rows (or (k, B) for k stacked batches).

    obs, next_obs: (B, *obs_shape) float32 — (obs_dim,) vectors, or (7, S, S) PaintGym planes;
    action: (B, act_dim) in [-1, 1]; reward: (B,); terminated: (B,) in {0, 1} (termination only,
    never a time limit). `extras`: further per-row fields a task kind adds (a candidate set), each
    (B, ...). Replays and Ray hand over numpy arrays; `to(device)` gives the tensors learners use.
    `decode`: a task kind's function that turns a compact batch (PaintGym's uint8 canvases) into
    the learners' observations after the move to the device; None when the batch is already so.
    """

    obs: Array
    action: Array
    reward: Array
    next_obs: Array
    terminated: Array
    extras: Mapping[str, Array] = field(default_factory=dict)
    decode: Callable[["Batch"], "Batch"] | None = None

    @classmethod
    def from_mapping(cls, values: Mapping[str, Array]) -> "Batch":
        """A Batch from a field -> array mapping; fields beyond FIELDS become extras."""
        missing = [f for f in FIELDS if f not in values]
        if missing:
            raise BatchError(f"a batch needs the fields {', '.join(FIELDS)}; missing: {', '.join(missing)}")
        return cls(**{f: values[f] for f in FIELDS}, extras={k: v for k, v in values.items() if k not in FIELDS})

    def __len__(self) -> int:
        return len(self.reward)

    def _map(self, fn: Any) -> "Batch":
        return Batch(*(fn(getattr(self, f)) for f in FIELDS), extras={k: fn(v) for k, v in self.extras.items()}, decode=self.decode)

    def to(self, device: str | torch.device = "cpu") -> "Batch":
        """The same rows as float tensors on `device` (numpy arrays are wrapped, read-only ones
        from Ray's object store copied first)."""
        device = torch.device(device)

        def tensor(x: Array) -> torch.Tensor:
            if isinstance(x, np.ndarray):
                x = torch.from_numpy(np.require(x, requirements="CW"))
            return x.to(device, non_blocking=True)

        moved = self._map(tensor)
        return moved.decode(moved) if moved.decode is not None else moved

    def unstack(self) -> list["Batch"]:
        """k batches from one stacked (k, B, ...) batch."""
        return [self._map(lambda x, i=i: x[i]) for i in range(len(self.reward))]

    @staticmethod
    def stack(batches: list["Batch"]) -> "Batch":
        """One (k, B, ...) numpy batch from k numpy batches."""
        first = batches[0]
        return Batch(*(np.stack([getattr(b, f) for b in batches]) for f in FIELDS),
                     extras={k: np.stack([b.extras[k] for b in batches]) for k in first.extras}, decode=first.decode)

    def replace(self, **changes: Array) -> "Batch":
        return dataclasses.replace(self, **changes)


def mixed_batch(real: Batch, imagined: Batch | None, real_rows: int) -> Batch:
    """A policy batch of an algorithm with a data model: the first `real_rows` rows of `real`,
    then the rows of `imagined` (its model buffer's), all of `real` when there are no imagined
    rows yet. Both on one device."""
    if imagined is None:
        return real
    n_real = min(real_rows, len(real))
    return Batch(*(torch.cat([getattr(real, f)[:n_real], getattr(imagined, f)]) for f in FIELDS))

