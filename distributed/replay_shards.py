"""The replay in shards: several replay actors, each with its env workers, its log and its snapshot.

One replay actor serialises every insert and every sampled batch of a run; at PaintGym's 128×128
setting it absorbs about 145 env steps/s (docs/benchmarks/ray.md). `ray.replay_shards` = N splits
it: env worker i inserts into shard i mod N only (its chunk ids, deduplication and restarts stay
with one shard), and each shard holds its workers' share of the capacity, the warm-up, the
minimum size and the run's `total_steps`. A learner's sample call draws each row's shard with
probability proportional to the shards' sizes (multinomial, per batch), so a batch is a uniform
draw over the union of the shards, as from one replay; the rows of a batch are in random order.

Each shard's rate limiter holds its consumers to the samples-per-insert ratio on its own rows,
within the run's tolerance (so over the union the band is up to N times as wide). A shard whose
workers have collected its share stops limiting samples: the others still finish theirs.

With N = 1 (the default) the one shard is the replay of earlier versions: actor "replay", log
`replay_log/`, snapshot `replay.arrow` in each checkpoint. With N > 1, shard k is actor
"replay <k>", logs to `replay_log/shard_<k>/` and snapshots to `shard_<k>/replay.arrow` in each
checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import ray

from afterstate_rl.distributed.actor_common import peer
from afterstate_rl.learners import Batch
from afterstate_rl.learners.batch import FIELDS
from afterstate_rl.run.config import RunConfig


@dataclass(frozen=True)
class Shard:
    """One replay shard of a run: its actor name, its env workers and its share of the run.

    folder: its place inside a checkpoint ("" with one shard: the checkpoint's own folder);
    log_folder: its write-ahead log, relative to the run folder; total_steps, warmup_steps,
    capacity, min_size: its workers' share of the run's (transitions).
    """

    index: int
    count: int
    workers: tuple[int, ...]
    total_steps: int
    warmup_steps: int
    capacity: int
    min_size: int

    @property
    def name(self) -> str:
        return "replay" if self.count == 1 else f"replay {self.index}"

    @property
    def folder(self) -> str:
        return "" if self.count == 1 else f"shard_{self.index}"

    @property
    def log_folder(self) -> str:
        return "replay_log" if self.count == 1 else f"replay_log/shard_{self.index}"

    def in_checkpoint(self, checkpoint: Path) -> Path:
        """The folder of this shard's snapshot inside a checkpoint folder."""
        return checkpoint / self.folder

    def snapshot_folders(self, checkpoints: Sequence[Path]) -> list[Path]:
        """Where this shard's snapshot is in each of `checkpoints` (checkpoint folders)."""
        return [self.in_checkpoint(folder) for folder in checkpoints]


def _split(total: int, weights: Sequence[int]) -> list[int]:
    """`total` in integer parts proportional to `weights`, summing to `total`."""
    bounds = np.cumsum([0, *weights])
    cuts = [total * int(b) // int(bounds[-1]) for b in bounds]
    return [b - a for a, b in zip(cuts, cuts[1:])]


def shard_of_worker(worker: int, count: int) -> int:
    return worker % count


def replay_shards(config: RunConfig) -> list[Shard]:
    """The replay shards of a Ray-runtime run of `config`, shard k serving env workers k, k+N, ..."""
    count, workers = config.ray.replay_shards, config.ray.num_workers
    served = [tuple(range(k, workers, count)) for k in range(count)]
    weights = [len(w) for w in served]
    rt = config.runtime
    parts = {name: _split(value, weights) for name, value in (
        ("total_steps", rt.total_steps), ("warmup_steps", rt.warmup_steps), ("capacity", rt.buffer_size),
        ("min_size", config.ray_plan.min_replay_size))}
    return [Shard(k, count, served[k], parts["total_steps"][k], parts["warmup_steps"][k], max(1, parts["capacity"][k]),
                  max(1, parts["min_size"][k])) for k in range(count)]


def shard_counts(sizes: Sequence[int], batch_size: int, num_batches: int, rng: np.random.Generator) -> np.ndarray:
    """(num_batches, shards) rows each batch takes from each shard: every row picks a shard with
    probability proportional to its size (equal shares while all are empty)."""
    sizes = np.asarray(sizes, dtype=float)
    p = sizes / sizes.sum() if sizes.sum() > 0 else np.full(len(sizes), 1 / len(sizes))
    return rng.multinomial(batch_size, p, size=num_batches)


def interleave(parts: Sequence[Batch | None], counts: np.ndarray, rng: np.random.Generator) -> Batch:
    """One stacked (num_batches, batch_size, ...) batch from each shard's flat rows: shard k's
    part holds counts[:, k].sum() rows, batch j's first, then batch j+1's; in each batch the rows
    of all shards take random places."""
    num_batches, batch_size = counts.shape[0], int(counts[0].sum())
    places = np.argsort(rng.random((num_batches, batch_size)), axis=1)  # a random permutation per batch
    starts = np.concatenate([np.zeros((num_batches, 1), int), np.cumsum(counts, axis=1)], axis=1)
    # Flat destination of each shard's rows: batch j's counts[j, k] rows of shard k go to places[j, starts[j, k]:starts[j, k+1]].
    dest = [np.concatenate([j * batch_size + places[j, starts[j, k]:starts[j, k + 1]] for j in range(num_batches)])
            for k in range(counts.shape[1])]
    first = next(p for p in parts if p is not None)

    def merged(get: Any) -> np.ndarray:
        sample = get(first)
        out = np.empty((num_batches * batch_size, *sample.shape[1:]), sample.dtype)
        for part, d in zip(parts, dest):
            if part is not None:
                out[d] = get(part)
        return out.reshape(num_batches, batch_size, *sample.shape[1:])

    return Batch(*(merged(lambda b, f=f: getattr(b, f)) for f in FIELDS),
                 extras={name: merged(lambda b, name=name: b.extras[name]) for name in first.extras}, decode=first.decode)


class ReplayClient:
    """A learner's handle on the replay's shards: one or a sequence of actor handles or names (`actor_common.peer`).

    `request` starts one sample call (a call per shard that contributes rows) and `ready`/`result`
    collect it, as a single ObjectRef would; `stats`, `rebase` and `contents` cover every shard."""

    def __init__(self, shards: Any, seed: int) -> None:
        self.shards = [peer(s) for s in (shards if isinstance(shards, (list, tuple)) else (shards,))]
        self.sizes = [0] * len(self.shards)  # each shard's size at its latest answer
        self.rng = np.random.default_rng(seed)

    def request(self, consumer: str, batch_size: int, num_batches: int, updates: int | None = None) -> tuple[list, np.ndarray | None]:
        if len(self.shards) == 1:
            return [self.shards[0].sample.remote(consumer, batch_size, num_batches, updates)], None
        counts = shard_counts(self.sizes, batch_size, num_batches, self.rng)
        rows = counts.sum(axis=0)
        return [s.sample.remote(consumer, int(n), 1, updates) if n else None for s, n in zip(self.shards, rows)], counts

    @staticmethod
    def ready(pending: tuple[list, Any], timeout: float) -> bool:
        refs = [r for r in pending[0] if r is not None]
        done, _ = ray.wait(refs, num_returns=len(refs), timeout=timeout)
        return len(done) == len(refs)

    def result(self, pending: tuple[list, np.ndarray | None]) -> Batch:
        refs, counts = pending
        answers = [None if r is None else ray.get(r) for r in refs]
        for k, answer in enumerate(answers):
            if answer is not None:
                self.sizes[k] = answer[1]
        if counts is None:
            return answers[0][0]
        parts = [None if a is None else a[0].unstack()[0] for a in answers]  # each shard's one (1, rows, ...) stack
        return interleave(parts, counts, self.rng)

    def stats(self) -> list[dict[str, Any]]:
        return ray.get([s.stats.remote() for s in self.shards])

    def consumer_updates(self, consumer: str, default: int) -> int:
        """The consumer's update count at its latest sample call to any shard."""
        return max((s["consumer_updates"].get(consumer, default) for s in self.stats()), default=default)

    def rebase(self, consumer: str) -> None:
        for s in self.shards:
            s.rebase.remote(consumer)

    def contents(self, at_least: int) -> tuple[int, dict[str, np.ndarray] | None]:
        """(transitions ever inserted in all shards, every shard's rows by field once that is at least `at_least`, else None)."""
        if len(self.shards) == 1:
            return ray.get(self.shards[0].contents.remote(at_least))
        inserted = sum(n for n, _ in ray.get([s.contents.remote(2**62) for s in self.shards]))
        if inserted < at_least:
            return inserted, None
        answers = ray.get([s.contents.remote(0) for s in self.shards])
        fields = answers[0][1]
        return sum(n for n, _ in answers), {f: np.concatenate([rows[f] for _, rows in answers]) for f in fields}


def merge_stats(stats: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The replay's stats over its shards, keyed as one replay's (ReplayActor.stats), plus
    "shards": each shard's own; "pid" is shard 0's, "pids" every shard's."""
    if len(stats) == 1:
        return {**stats[0], "pids": [stats[0]["pid"]], "shards": list(stats)}
    total = {k: sum(s[k] for s in stats) for k in ("size", "inserted", "duplicates_dropped", "blocked_insert_s", "blocked_sample_s",
                                                 "restored_inserted", "restored_snapshot", "busy_s", "blocked_s")}
    consumers = list(stats[0]["samples"])
    samples = {c: sum(s["samples"][c] for s in stats) for c in consumers}
    counted = sum(s["counted"] for s in stats)
    updates: dict[str, int] = {}
    for s in stats:
        for c, n in s["consumer_updates"].items():
            updates[c] = max(updates.get(c, n), n)
    wall = max(s["wall_s"] for s in stats)
    return {**total, "samples": samples, "samples_per_insert": {c: (n / counted if counted else None) for c, n in samples.items()},
            "counted": counted, "inserted_by_source": {i: n for s in stats for i, n in s["inserted_by_source"].items()},
            "consumer_updates": updates, "pid": stats[0]["pid"], "pids": [s["pid"] for s in stats], "wall_s": wall,
            "busy_fraction": float(np.mean([s["busy_fraction"] for s in stats])),
            "blocked_fraction": float(np.mean([s["blocked_fraction"] for s in stats])), "shards": list(stats)}
