"""The replay actor's write-ahead log: zero-loss replay across replay restarts.

Reverb-style snapshots lose whatever was inserted after the last one. Here every chunk the replay
actor accepts is first appended to a log segment (an Arrow IPC stream, one record batch per chunk)
beside the run's checkpoints, and a restarted replay loads the newest snapshot and re-applies the
logged chunks inserted after it, in order: the buffer is rebuilt exactly as it was.

Layout: `<run>/replay_log/from_<inserted>.arrow`, a new segment started at every snapshot (named by
the buffer's `inserted` count at that moment). A segment is deleted once every checkpoint still on
disk holds a snapshot taken after its last chunk.

Exactly once: each chunk carries (source, epoch, seq). An env worker registers with the replay
for a new epoch when it starts (or restarts) and numbers its chunks 0, 1, ... within it; the
replay keeps the ids it applied (`Sources`, in the log and beside each snapshot) and drops a
chunk it has already applied (Ray re-sends an insert whose reply the killed replay never gave).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import pyarrow as pa

from afterstate_rl.envs import Chunk
from afterstate_rl.replay.buffer import REPLAY_FILE, ReplayError

_SEGMENT = re.compile(r"^from_(\d+)\.arrow$")
SOURCES_FILE = "replay_sources.json"  # beside a snapshot: the (epoch, seq) applied per source


@dataclass(frozen=True)
class ChunkId:
    """Which chunk of which producer: `seq` counts the chunks of incarnation `epoch` of `source`."""

    source: int
    epoch: int
    seq: int


class Sources:
    """Which chunks were applied (per source and epoch: every seq up to `contiguous`, and the ones
    above it), the transitions inserted from each source, and the epochs handed out. A set, not a
    high-water mark: Ray may run an async actor's calls out of submission order, so seq k+1 can
    be applied before k, and k is then new, not a duplicate."""

    def __init__(self, applied: dict[tuple[int, int], tuple[int, set[int]]] | None = None,
                 counts: dict[int, int] | None = None, epochs: dict[int, int] | None = None) -> None:
        self.applied_ids: dict[tuple[int, int], tuple[int, set[int]]] = dict(applied or {})
        self.counts: dict[int, int] = dict(counts or {})
        self.epochs: dict[int, int] = dict(epochs or {})

    def is_new(self, cid: ChunkId) -> bool:
        contiguous, above = self.applied_ids.get((cid.source, cid.epoch), (-1, set()))
        return cid.seq > contiguous and cid.seq not in above

    def applied(self, cid: ChunkId, transitions: int) -> None:
        key = (cid.source, cid.epoch)
        contiguous, above = self.applied_ids.get(key, (-1, set()))
        above = above | {cid.seq}
        while contiguous + 1 in above:
            contiguous += 1
            above.discard(contiguous)
        self.applied_ids[key] = (contiguous, above)
        self.counts[cid.source] = self.counts.get(cid.source, 0) + transitions
        self.epochs[cid.source] = max(self.epochs.get(cid.source, -1), cid.epoch)

    def next_epoch(self, source: int) -> int:
        self.epochs[source] = self.epochs.get(source, -1) + 1
        return self.epochs[source]

    def save(self, path: Path, inserted: int) -> None:
        """Beside a snapshot holding `inserted` transitions."""
        path.write_text(json.dumps({
            "inserted": inserted, "epochs": {str(s): e for s, e in self.epochs.items()},
            "applied": [[s, e, c, sorted(above)] for (s, e), (c, above) in self.applied_ids.items()],
            "counts": {str(s): n for s, n in self.counts.items()}}))

    @classmethod
    def load(cls, path: Path) -> "Sources":
        if not path.is_file():  # a snapshot written before the log existed
            return cls()
        doc = json.loads(path.read_text())
        return cls({(int(s), int(e)): (int(c), set(map(int, above))) for s, e, c, above in doc["applied"]},
                   {int(s): int(n) for s, n in doc["counts"].items()}, {int(s): int(e) for s, e in doc["epochs"].items()})

    @staticmethod
    def snapshot_inserted(path: Path) -> int:
        """`inserted` of the snapshot beside `path` (0 when unknown: nothing may be pruned for it)."""
        try:
            return int(json.loads(path.read_text())["inserted"])
        except (OSError, ValueError, KeyError):
            return 0


def _to_batch(start: int, cid: ChunkId, chunk: Chunk) -> pa.RecordBatch:
    header = {"start": start, "lanes": chunk.lanes, "source": cid.source, "epoch": cid.epoch, "seq": cid.seq}
    columns = {name: pa.array([value]) for name, value in header.items()}
    layout = {}
    for name, values in chunk.rows.items():
        values = np.ascontiguousarray(values)
        # One large_binary value over the array's own memory (no copy before the file write).
        offsets = pa.py_buffer(np.array([0, values.nbytes], np.int64))
        columns[f"field.{name}"] = pa.LargeBinaryArray.from_buffers(pa.large_binary(), 1, [None, offsets, pa.py_buffer(values)])
        layout[name] = [values.dtype.str, list(values.shape)]
    columns["layout"] = pa.array([json.dumps(layout)])
    return pa.RecordBatch.from_pydict(columns)


def _from_batch(batch: pa.RecordBatch) -> tuple[int, ChunkId, Chunk]:
    layout = json.loads(batch.column("layout")[0].as_py())
    rows = {name: np.frombuffer(batch.column(f"field.{name}").buffers()[2], dtype=np.dtype(dtype), count=int(np.prod(shape))).reshape(shape).copy()
            for name, (dtype, shape) in layout.items()}
    cid = ChunkId(int(batch.column("source")[0].as_py()), int(batch.column("epoch")[0].as_py()), int(batch.column("seq")[0].as_py()))
    return int(batch.column("start")[0].as_py()), cid, Chunk(rows, int(batch.column("lanes")[0].as_py()), cid.source)


class ReplayLog:
    """Append-only log of the chunks a replay applied, in segments started at each snapshot."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._writer: pa.ipc.RecordBatchStreamWriter | None = None
        self._sink: pa.OSFile | None = None

    def segments(self) -> list[tuple[int, Path]]:
        found = [(int(m.group(1)), p) for p in self.folder.iterdir() if (m := _SEGMENT.match(p.name))]
        return sorted(found)

    def start_segment(self) -> None:
        """Close the current segment: the next chunk starts a new one, named by the buffer's
        `inserted` count before it (at a snapshot, or where a restored replay ends)."""
        self.close()

    def append(self, start: int, cid: ChunkId, chunk: Chunk) -> None:
        """Log a chunk before it is applied; `start` is the buffer's `inserted` count before it.
        A segment file of that name already there holds no complete record (else the restored
        replay would have applied it and be past `start`), so it is written over."""
        batch = _to_batch(start, cid, chunk)
        if self._writer is None:
            self._sink = pa.OSFile(str(self.folder / f"from_{start:012d}.arrow"), "wb")
            self._writer = pa.ipc.new_stream(self._sink, batch.schema)
        self._writer.write_batch(batch)
        self._sink.flush()  # in the OS's hands: survives the process being killed

    def read_after(self, inserted: int) -> Iterator[tuple[ChunkId, Chunk]]:
        """Chunks logged with start >= `inserted`, oldest first. A segment's torn last record (the
        process died mid-write, so that insert was never acknowledged) ends it."""
        for _, path in self.segments():
            try:
                reader = pa.ipc.open_stream(pa.memory_map(str(path)))
            except (pa.ArrowInvalid, OSError):
                continue  # nothing complete was written to it
            while True:
                try:
                    batch = reader.read_next_batch()
                except StopIteration:
                    break
                except (pa.ArrowInvalid, OSError):
                    break
                start, cid, chunk = _from_batch(batch)
                if start >= inserted:
                    yield cid, chunk

    def prune(self, covered: int) -> None:
        """Delete segments whose every chunk is older than `covered` (the `inserted` count of the
        oldest snapshot still kept): a segment ends where the next one starts."""
        segments = self.segments()
        for (_, path), (next_start, _) in zip(segments, segments[1:]):
            if next_start <= covered:
                path.unlink(missing_ok=True)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._sink.close()
        self._writer, self._sink = None, None


class LoggedReplay:
    """A replay buffer with the ids of the chunks it applied and its write-ahead log (None: off):
    the replay actor's bookkeeping, apart from Ray and the rate limiter.

    `restore` rebuilds it after a start, a crash or a resume; `insert` logs a chunk before it is
    applied, and applies each chunk id once; `snapshot` writes the buffer and its ids into a
    checkpoint and starts a new log segment.
    """

    def __init__(self, buffer: Any, sources: Sources | None = None, log: ReplayLog | None = None) -> None:
        self.buffer, self.sources, self.log = buffer, sources or Sources(), log
        self.duplicates = 0  # re-sent chunks dropped (already applied)
        self.restored_snapshot = self.restored_inserted = buffer.inserted

    @classmethod
    def restore(cls, checkpoints: Sequence[Path], empty: Callable[[], Any], load: Callable[[Path], Any],
                log: ReplayLog | None) -> "LoggedReplay":
        """The replay of the newest of `checkpoints` (oldest first) whose snapshot `load`s, or
        `empty()`, then every logged chunk inserted after it that it does not hold yet."""
        buffer, sources = None, Sources()
        for folder in reversed(checkpoints):
            try:
                buffer = load(folder / REPLAY_FILE)
            except (ReplayError, OSError):
                continue
            sources = Sources.load(folder / SOURCES_FILE)
            break
        replay = cls(empty() if buffer is None else buffer, sources, log)
        if log is not None:
            for cid, chunk in log.read_after(replay.buffer.inserted):
                if replay.sources.is_new(cid):
                    replay._apply(cid, chunk)
            log.start_segment()
        replay.restored_inserted = replay.buffer.inserted
        return replay

    def _apply(self, cid: ChunkId, chunk: Chunk) -> None:
        self.buffer.add(chunk)
        self.sources.applied(cid, len(chunk))

    def insert(self, cid: ChunkId, chunk: Chunk) -> bool:
        """Log, then store, a chunk not applied before; False (counted in `duplicates`) for one
        that was, which is dropped."""
        if not self.sources.is_new(cid):
            self.duplicates += 1
            return False
        if self.log is not None:
            self.log.append(self.buffer.inserted, cid, chunk)
        self._apply(cid, chunk)
        return True

    def snapshot(self, path: Path, kept: Sequence[Path]) -> int:
        """The buffer to `path` with its chunk ids beside it; a new log segment; the segments that
        every checkpoint in `kept` (those still on disk) already holds are deleted. Returns the
        transitions ever inserted that the snapshot holds."""
        self.buffer.save(path)
        self.sources.save(path.parent / SOURCES_FILE, self.buffer.inserted)
        if self.log is not None:
            self.log.start_segment()
            self.log.prune(min((Sources.snapshot_inserted(folder / SOURCES_FILE) for folder in kept), default=0))
        return self.buffer.inserted
