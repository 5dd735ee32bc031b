"""Replay storage: preallocated numpy ring arrays, one per field, with Arrow IPC snapshots.

Every replay has the same interface, whatever the task kind's storage spec:
    make_replay(spec, capacity) · replay.add(chunk) · replay.sample(batch_size, rng[, num_batches]) -> Batch
    · replay.save(path) · load_replay(path, spec) · len(replay) · replay.inserted
The same objects back the local runtime and (wrapped in a Ray actor) the distributed one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from afterstate_rl.envs import CanvasStorage, Chunk, VectorStorage
from afterstate_rl.envs.kinds import FieldSpec, transition_fields
from afterstate_rl.learners import Batch
from afterstate_rl.replay.canvas import CanvasReplay, ReplayError

__all__ = ["REPLAY_FILE", "CanvasReplay", "FieldSpec", "ReplayBuffer", "ReplayError", "load_replay", "make_replay", "transition_fields"]

REPLAY_FILE = "replay.arrow"  # a checkpoint's replay snapshot, beside its state.pt


class ReplayBuffer:
    """A fixed-capacity ring of transitions; the oldest rows are overwritten once it is full."""

    def __init__(self, capacity: int, fields: FieldSpec) -> None:
        if capacity < 1:
            raise ReplayError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.fields = {name: (tuple(shape), np.dtype(dtype)) for name, (shape, dtype) in fields.items()}
        self._data = {name: np.empty((capacity, *shape), dtype) for name, (shape, dtype) in self.fields.items()}
        self._next = 0  # physical row the next insert writes
        self.size = 0
        self.inserted = 0  # rows ever inserted, including overwritten ones

    def __len__(self) -> int:
        return self.size

    @property
    def bytes_per_transition(self) -> int:
        return sum(int(np.prod(shape, dtype=np.int64)) * dtype.itemsize for shape, dtype in self.fields.values())

    @classmethod
    def from_spec(cls, spec: VectorStorage, capacity: int) -> "ReplayBuffer":
        return cls(capacity, spec.fields)

    def add(self, chunk: Chunk) -> None:
        """Insert a chunk's n rows: every field, each an array of shape (n, *field_shape)."""
        rows = chunk.rows
        if set(rows) != set(self.fields):
            raise ReplayError(f"rows have fields {sorted(rows)}, the buffer stores {sorted(self.fields)}")
        n = len(next(iter(rows.values())))
        for name, (shape, _) in self.fields.items():
            if rows[name].shape != (n, *shape):
                raise ReplayError(f"field {name!r} has shape {rows[name].shape}, expected {(n, *shape)}")
        if n > self.capacity:  # only the newest `capacity` rows would survive
            rows = {k: v[-self.capacity :] for k, v in rows.items()}
            self.inserted += n - self.capacity
            n = self.capacity
        # At most two contiguous slices (the ring wraps once): several times faster than fancy indexing.
        first = min(n, self.capacity - self._next)
        for name in self.fields:
            target, value = self._data[name], rows[name]
            target[self._next : self._next + first] = value[:first]
            if first < n:
                target[: n - first] = value[first:]
        self._next = int((self._next + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)
        self.inserted += n

    def contents(self) -> dict[str, np.ndarray]:
        """The filled rows of every field, (size, ...) views in storage order (not copies: read only).
        MBPO fits its model on all of them."""
        return {name: array[: self.size] for name, array in self._data.items()}

    def sample_rows(self, batch_size: int, rng: np.random.Generator, num_batches: int | None = None) -> dict[str, np.ndarray]:
        """`batch_size` rows drawn uniformly with replacement, shaped (B, ...); with
        `num_batches` = k, k independent batches at once, shaped (k, B, ...)."""
        if self.size == 0:
            raise ReplayError("cannot sample from an empty replay buffer")
        shape = (batch_size,) if num_batches is None else (num_batches, batch_size)
        idx = rng.integers(0, self.size, size=shape)
        return {name: array[idx] for name, array in self._data.items()}

    def sample(self, batch_size: int, rng: np.random.Generator, num_batches: int | None = None) -> Batch:
        """`sample_rows` as a Batch of numpy arrays (fields beyond s, a, r, s₁, d₁ become extras)."""
        return Batch.from_mapping(self.sample_rows(batch_size, rng, num_batches))

    # ----- snapshots -----------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write the filled rows and the ring position as one Arrow IPC file, atomically."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with pa.OSFile(str(tmp), "wb") as sink:
            self._write(sink)
        os.replace(tmp, path)

    def _write(self, sink: pa.NativeFile) -> None:
        columns, names = [], []
        for name, (shape, dtype) in self.fields.items():
            flat = pa.array(self._data[name][: self.size].reshape(-1))
            width = int(np.prod(shape, dtype=np.int64))
            columns.append(pa.FixedSizeListArray.from_arrays(flat, width) if shape else flat)
            names.append(name)
        meta = {"capacity": self.capacity, "next": self._next, "size": self.size, "inserted": self.inserted,
                "fields": {n: [list(s), d.str] for n, (s, d) in self.fields.items()}}
        table = pa.Table.from_arrays(columns, names=names).replace_schema_metadata({"afterstate_replay": json.dumps(meta)})
        with pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)

    @classmethod
    def load(cls, path: str | os.PathLike, spec: VectorStorage | None = None) -> "ReplayBuffer":
        """Read a snapshot written by `save`; raises ReplayError naming the file if it is bad, or
        if its fields are not those of `spec` (when given)."""
        try:
            with pa.memory_map(str(path), "r") as source:
                table = pa.ipc.open_file(source).read_all()
            meta = json.loads(table.schema.metadata[b"afterstate_replay"])
        except (OSError, pa.ArrowException, KeyError, TypeError, ValueError) as exc:
            raise ReplayError(f"replay snapshot {path} is unreadable or corrupt: {exc}") from exc
        fields = {n: (tuple(s), np.dtype(d)) for n, (s, d) in meta["fields"].items()}
        if spec is not None and fields != {n: (tuple(s), np.dtype(d)) for n, (s, d) in spec.fields.items()}:
            raise ReplayError(f"replay snapshot {path} stores the fields {fields}, this task stores {spec.fields}")
        buffer = cls(meta["capacity"], fields)
        if table.num_rows != meta["size"]:
            raise ReplayError(f"replay snapshot {path} holds {table.num_rows} rows, its header says {meta['size']}")
        for name, (shape, dtype) in fields.items():
            column = table.column(name).combine_chunks()
            flat = column.flatten() if shape else column
            buffer._data[name][: meta["size"]] = flat.to_numpy(zero_copy_only=False).astype(dtype, copy=False).reshape(-1, *shape)
        buffer._next, buffer.size, buffer.inserted = meta["next"], meta["size"], meta["inserted"]
        return buffer

    def same_contents(self, other: "ReplayBuffer") -> bool:
        """True when both hold the same rows at the same ring positions (used by tests and resume checks)."""
        return (
            self.capacity == other.capacity
            and self.size == other.size
            and self._next == other._next
            and self.fields == other.fields
            and all(np.array_equal(self._data[n][: self.size], other._data[n][: other.size]) for n in self.fields)
        )


# Storage spec type -> the replay class that implements it (`from_spec`, `load(path, spec)`).
REPLAYS: dict[type, Any] = {VectorStorage: ReplayBuffer, CanvasStorage: CanvasReplay}


def _replay_class(spec: Any) -> Any:
    if type(spec) not in REPLAYS:
        raise ReplayError(f"no replay stores {type(spec).__name__}; known storage specs: {', '.join(t.__name__ for t in REPLAYS)}")
    return REPLAYS[type(spec)]


def make_replay(spec: VectorStorage | CanvasStorage, capacity: int) -> Any:
    """An empty replay of `capacity` transitions laid out as the task kind's storage spec says."""
    return _replay_class(spec).from_spec(spec, capacity)


def load_replay(path: str | os.PathLike, spec: VectorStorage | CanvasStorage) -> Any:
    """The replay snapshot at `path`, checked against the storage spec (ReplayError if bad)."""
    return _replay_class(spec).load(path, spec)
