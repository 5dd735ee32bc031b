"""PaintGym replay that stores each canvas once: about one uint8 canvas per transition.

A transition is (C_t, I, t, a_t, r_t, C_{t+1}, d). Within an env lane C_{t+1} of one transition is
C_t of the next, so canvases live in a ring of F frames and transitions hold frame ids; the target
I is stored as its data-set index into `targets`.

Frame ring sizing and liveness. Frame ids count up from 0 (`frames_written`); id f lives in slot
f % F while f >= frames_written - F. Each row writes its next canvas as a new frame, and its canvas
too when it cannot reuse its lane's previous next canvas (step 0, a step gap, or a previous frame
more than R = 4·max_lanes frames old). Hence every stored canvas id is at least next_id - R, and
next ids grow with insertion order, so after each add the oldest rows with next_id <
frames_written - F + R + 1 are dropped (normally none): a sampled frame can never be overwritten
(`sample` checks it too). With episodes of at least `episode_steps` steps,
    F = capacity + ceil(capacity / episode_steps) + 5·max_lanes + 1
frames hold `capacity` transitions plus one fresh canvas per episode start and per lane; shorter
episodes, or sources whose chunks arrive more than R frames apart, stay correct but may keep
slightly fewer than `capacity` transitions.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa

from afterstate_rl.envs import CanvasStorage, Chunk
from afterstate_rl.envs.kinds import canvas_batch_planes, canvas_frame_count, canvas_row_bytes
from afterstate_rl.learners import Batch


class ReplayError(ValueError):
    """A replay refused rows, a sample or a snapshot (also raised by replay.ReplayBuffer)."""

_RING = ("canvas_id", "next_id", "target_index", "step", "action", "reward", "terminated")
_META = ("capacity", "canvas_shape", "act_dim", "max_lanes", "episode_steps", "num_targets",
         "next", "size", "inserted", "frames_written", "lanes")
_KINDS = {"canvas": "u", "next_canvas": "u", "target_index": "iu", "step": "iu",
          "action": "fiub", "reward": "fiub", "terminated": "fiub"}


class CanvasReplay:
    """A fixed-capacity ring of PaintGym transitions whose canvases share a ring of uint8 frames."""

    def __init__(self, capacity: int, canvas_shape: tuple[int, int, int], act_dim: int, targets: np.ndarray,
                 max_lanes: int = 1024, episode_steps: int = 50) -> None:
        """targets: (N, H, W, 3) uint8 data-set images; canvas_shape: (H, W, 3); max_lanes: the most
        lanes one `add` may carry; episode_steps: the shortest episode the frame ring is sized for."""
        if capacity < 1 or max_lanes < 1 or episode_steps < 1:
            raise ReplayError(f"capacity, max_lanes and episode_steps must be >= 1, "
                              f"got {capacity}, {max_lanes}, {episode_steps}")
        self.canvas_shape = tuple(int(s) for s in canvas_shape)
        if targets.ndim != 4 or targets.dtype != np.uint8 or tuple(targets.shape[1:]) != self.canvas_shape:
            raise ReplayError(f"targets must be (N, *{self.canvas_shape}) uint8, got {targets.shape} {targets.dtype}")
        self.capacity, self.act_dim, self.targets = capacity, act_dim, targets
        self.max_lanes, self.episode_steps = max_lanes, episode_steps
        self._decode = functools.partial(canvas_batch_planes, episode_steps=episode_steps)
        self.num_frames = canvas_frame_count(capacity, episode_steps, max_lanes)
        self._reuse_window = 4 * max_lanes
        self._frames = np.empty((self.num_frames, *self.canvas_shape), np.uint8)
        i64, f32 = np.int64, np.float32
        self._data = {"canvas_id": np.empty(capacity, i64), "next_id": np.empty(capacity, i64),
                      "target_index": np.empty(capacity, i64), "step": np.empty(capacity, i64),
                      "action": np.empty((capacity, act_dim), f32), "reward": np.empty(capacity, f32),
                      "terminated": np.empty(capacity, f32)}
        self._lanes: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # source -> (last next_id, its step + 1)
        self._next = 0  # physical row the next insert writes
        self.size = 0
        self.inserted = 0  # rows ever inserted, including overwritten ones
        self.frames_written = 0

    def __len__(self) -> int:
        return self.size

    @property
    def bytes_per_transition(self) -> float:
        """Bytes of the frame ring and the transition ring over capacity (targets not counted)."""
        return (self._frames.nbytes + sum(a.nbytes for a in self._data.values())) / self.capacity

    @staticmethod
    def capacity_for_bytes(budget_bytes: int, canvas_shape: tuple[int, int, int], act_dim: int,
                           episode_steps: int, max_lanes: int = 1024) -> int:
        """The largest capacity whose arrays fit in `budget_bytes` (0 if none does)."""
        frame, row = int(np.prod(canvas_shape)), canvas_row_bytes(act_dim)

        def total(c: int) -> int:
            return canvas_frame_count(c, episode_steps, max_lanes) * frame + c * row

        c = max(int((budget_bytes - (5 * max_lanes + 2) * frame) / (frame * (1 + 1 / episode_steps) + row)), 0)
        while c > 0 and total(c) > budget_bytes:
            c -= 1
        while total(c + 1) <= budget_bytes:
            c += 1
        return c

    def _check(self, rows: dict[str, np.ndarray]) -> int:
        if set(rows) != set(_KINDS):
            raise ReplayError(f"rows have fields {sorted(rows)}, the buffer stores {sorted(_KINDS)}")
        n = len(rows["canvas"])
        tails = {"canvas": self.canvas_shape, "next_canvas": self.canvas_shape, "action": (self.act_dim,)}
        for name, kinds in _KINDS.items():
            value, want = rows[name], (n, *tails.get(name, ()))
            if value.shape != want or value.dtype.kind not in kinds or (kinds == "u" and value.dtype != np.uint8):
                need = "uint8" if kinds == "u" else "integer" if kinds == "iu" else "numeric"
                raise ReplayError(f"field {name!r}: expected shape {want} {need}, got {value.shape} {value.dtype}")
        index = rows["target_index"]
        bad = (index < 0) | (index >= len(self.targets))
        if bad.any():
            raise ReplayError(f"field 'target_index': expected values in [0, {len(self.targets)}), got {index[bad][0]}")
        if (rows["step"] < 0).any():
            raise ReplayError("field 'step': expected values >= 0, got a negative step")
        return n

    @classmethod
    def from_spec(cls, spec: CanvasStorage, capacity: int) -> "CanvasReplay":
        return cls(capacity, spec.canvas_shape, spec.act_dim, spec.targets, spec.max_lanes, spec.episode_steps)

    def add(self, chunk: Chunk) -> None:
        """Insert a chunk of its source's n = T·lanes rows in time-major order."""
        self.add_rows(chunk.rows, chunk.lanes, chunk.source)

    def add_rows(self, rows: dict[str, np.ndarray], lanes: int, source: int = 0) -> None:
        """Insert n = T·lanes rows in time-major order (row k: lane k % lanes of vector step k // lanes).

        rows: canvas, next_canvas (n, H, W, 3) uint8; target_index, step (n,) int; action (n, act_dim);
        reward, terminated (n,). A row reuses its lane's previous next canvas as its canvas when
        step > 0 follows that row's step and the frame is recent; otherwise its canvas is a new frame.
        """
        rows = {k: np.asarray(v) for k, v in rows.items()}
        n = self._check(rows)
        if not 1 <= lanes <= self.max_lanes or n % lanes:
            raise ReplayError(f"lanes must be in [1, {self.max_lanes}] and divide the {n} rows, got {lanes}")
        if n == 0:
            return
        prev_id, prev_next_step = self._lanes.get(source, (None, None))
        if prev_id is None or len(prev_id) != lanes:  # a new source, or it changed its lane count
            prev_id, prev_next_step = np.full(lanes, -1, np.int64), np.full(lanes, -1, np.int64)
        if n > self.capacity:  # only whole vector steps among the newest `capacity` rows survive
            keep = self.capacity // lanes * lanes
            if keep == 0:
                raise ReplayError(f"capacity {self.capacity} is smaller than one vector step of {lanes} lanes")
            rows, self.inserted = {k: v[n - keep:] for k, v in rows.items()}, self.inserted + n - keep
            n, prev_id = keep, np.full(lanes, -1, np.int64)
        steps = rows["step"].astype(np.int64).reshape(-1, lanes)  # (T, lanes)
        reuse = steps > 0
        reuse[1:] &= steps[1:] == steps[:-1] + 1
        recent = prev_id >= self.frames_written + 2 * lanes - self._reuse_window
        reuse[0] &= (prev_id >= 0) & recent & (steps[0] == prev_next_step)
        fresh = ~reuse.reshape(-1)
        end = self.frames_written + np.cumsum(fresh + 1)  # frame counter after each row's frames
        next_id = end - 1
        canvas_id = np.where(reuse, np.concatenate([prev_id[None], next_id.reshape(-1, lanes)[:-1]]),
                             (end - 2).reshape(-1, lanes)).reshape(-1)
        self.frames_written = int(end[-1])
        alive = self.frames_written - self.num_frames  # ids below this are overwritten by this call
        live_next, live_canvas = next_id >= alive, fresh & (canvas_id >= alive)
        self._frames[next_id[live_next] % self.num_frames] = rows["next_canvas"][live_next]
        self._frames[canvas_id[live_canvas] % self.num_frames] = rows["canvas"][live_canvas]
        idx = (self._next + np.arange(n)) % self.capacity
        values = {"canvas_id": canvas_id, "next_id": next_id, **{k: rows[k] for k in _RING[2:]}}
        for name in _RING:
            self._data[name][idx] = values[name]
        self._lanes[source] = (next_id[-lanes:].copy(), steps[-1] + 1)
        self._next = int((self._next + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)
        self.inserted += n
        self._evict(alive + self._reuse_window + 1)

    def _order(self) -> np.ndarray:
        """Physical rows of the stored transitions, oldest first."""
        return (self._next - self.size + np.arange(self.size)) % self.capacity

    def _evict(self, threshold: int) -> None:
        """Drop the oldest rows whose next_id < threshold (next ids increase with insertion order)."""
        start = (self._next - self.size) % self.capacity
        segments = [(start, min(start + self.size, self.capacity)), (0, max(start + self.size - self.capacity, 0))]
        for lo, hi in segments:
            k = int(np.searchsorted(self._data["next_id"][lo:hi], threshold))
            self.size -= k
            if k < hi - lo:
                break

    def sample(self, batch_size: int, rng: np.random.Generator, num_batches: int | None = None) -> Batch:
        """B transitions as a compact Batch: obs, next_obs the (B, H, W, 3) uint8 canvases, extras
        target (B, H, W, 3) uint8 and step (B,); `Batch.to(device)` turns them into the learners'
        (B, 7, H, W) planes there (k stacked batches, (k, B, ...), with `num_batches` = k)."""
        if num_batches is not None:
            return Batch.stack([self.sample(batch_size, rng) for _ in range(num_batches)])
        rows = self.sample_rows(batch_size, rng)
        return Batch(rows["canvas"], rows["action"], rows["reward"], rows["next_canvas"], rows["terminated"],
                     extras={"target": rows["target"], "step": rows["step"]}, decode=self._decode)

    def sample_rows(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """B transitions uniformly with replacement: canvas, next_canvas, target (B, H, W, 3) uint8;
        target_index, step (B,) int64; action (B, act_dim), reward, terminated (B,) float32."""
        if self.size == 0:
            raise ReplayError("cannot sample from an empty replay buffer")
        rows = (self._next - self.size + rng.integers(0, self.size, size=batch_size)) % self.capacity
        out = {name: self._data[name][rows] for name in _RING}
        canvas_id, next_id = out.pop("canvas_id"), out.pop("next_id")
        if canvas_id.min() < self.frames_written - self.num_frames:  # guaranteed by _evict; never trust it blindly
            raise ReplayError("internal error: a stored transition refers to an overwritten canvas frame")
        out["canvas"] = self._frames[canvas_id % self.num_frames]
        out["next_canvas"] = self._frames[next_id % self.num_frames]
        out["target"] = self.targets[out["target_index"]]
        return out

    # ----- snapshots -----------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write the stored rows (oldest first), the live frames and the lane state as one Arrow IPC
        file, atomically; every column is one row holding a list of all its values."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        order = self._order()
        columns = {name: self._data[name][order] for name in _RING}
        columns["frames"] = self._frames[: min(self.frames_written, self.num_frames)]  # physical slots
        arrays = []
        for value in columns.values():
            inner = pa.array(value.reshape(-1))
            width = int(np.prod(value.shape[1:], dtype=np.int64))
            inner = pa.FixedSizeListArray.from_arrays(inner, width) if value.ndim > 1 else inner
            arrays.append(pa.LargeListArray.from_arrays(pa.array([0, len(value)], pa.int64()), inner))
        lanes = [[s, ids.tolist(), st.tolist()] for s, (ids, st) in self._lanes.items()]
        meta = dict(zip(_META, (self.capacity, list(self.canvas_shape), self.act_dim, self.max_lanes,
                                self.episode_steps, len(self.targets), self._next, self.size, self.inserted,
                                self.frames_written, lanes)))
        table = pa.Table.from_arrays(arrays, names=list(columns))
        table = table.replace_schema_metadata({"afterstate_canvas_replay": json.dumps(meta)})
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike, spec: CanvasStorage | np.ndarray) -> "CanvasReplay":
        """Read a snapshot written by `save`; raises ReplayError naming the file if it is bad or
        was taken with a different data set (length or image shape of the spec's `targets`)."""
        targets = spec.targets if isinstance(spec, CanvasStorage) else spec
        try:
            with pa.memory_map(str(path), "r") as source:
                table = pa.ipc.open_file(source).read_all()
            meta = json.loads(table.schema.metadata[b"afterstate_canvas_replay"])
            meta = {k: meta[k] for k in _META}
            columns = {name: table.column(name).chunk(0).values for name in (*_RING, "frames")}
            columns = {k: (v.flatten() if isinstance(v, pa.FixedSizeListArray) else v).to_numpy(zero_copy_only=False)
                       for k, v in columns.items()}
        except (OSError, pa.ArrowException, KeyError, TypeError, ValueError, IndexError) as exc:
            raise ReplayError(f"replay snapshot {path} is unreadable or corrupt: {exc}") from exc
        shape = tuple(meta["canvas_shape"])
        if len(targets) != meta["num_targets"] or tuple(targets.shape[1:]) != shape:
            raise ReplayError(f"replay snapshot {path} was taken with {meta['num_targets']} targets of shape "
                              f"{shape}, got {len(targets)} of shape {tuple(targets.shape[1:])}")
        buf = cls(meta["capacity"], shape, meta["act_dim"], targets, meta["max_lanes"], meta["episode_steps"])
        buf._next, buf.size, buf.inserted = meta["next"], meta["size"], meta["inserted"]
        buf.frames_written = meta["frames_written"]
        live = min(buf.frames_written, buf.num_frames)
        want = {k: buf.size * (buf.act_dim if k == "action" else 1) for k in _RING}
        want["frames"] = live * int(np.prod(shape))
        if any(columns[k].size != v for k, v in want.items()):
            raise ReplayError(f"replay snapshot {path} holds columns of the wrong length for its header")
        order = buf._order()
        for name in _RING:
            buf._data[name][order] = columns[name].reshape(buf.size, *buf._data[name].shape[1:])
        buf._frames[:live] = columns["frames"].reshape(live, *shape)
        buf._lanes = {int(s): (np.array(ids, np.int64), np.array(st, np.int64)) for s, ids, st in meta["lanes"]}
        return buf

    def same_contents(self, other: "CanvasReplay") -> bool:
        """True when both hold the same transitions, frames, ring positions and lane state."""
        live = min(self.frames_written, self.num_frames)
        same_lanes = self._lanes.keys() == other._lanes.keys() and all(
            np.array_equal(a, b) for s in self._lanes for a, b in zip(self._lanes[s], other._lanes[s]))
        keys = ("capacity", "canvas_shape", "act_dim", "num_frames", "size", "_next", "frames_written")
        return (
            all(getattr(self, k) == getattr(other, k) for k in keys)
            and same_lanes
            and all(np.array_equal(self._data[n][self._order()], other._data[n][other._order()]) for n in _RING)
            and np.array_equal(self._frames[:live], other._frames[:live])
        )
