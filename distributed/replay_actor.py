"""The ReplayActor: the run's replay (or one shard of it: replay_shards.py) behind Ray, with its
rate limiter and write-ahead log.

A restarted replay actor recovers from the newest snapshot plus its write-ahead log (replay_log),
so a kill at any moment loses nothing."""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import ray

from afterstate_rl.distributed.actor_common import Clock, was_reconstructed
from afterstate_rl.distributed.replay_shards import replay_shards
from afterstate_rl.distributed.resources import REPLAY_CPUS, ResourceError
from afterstate_rl.envs import Chunk, task_kind
from afterstate_rl.learners import Batch
from afterstate_rl.replay.buffer import load_replay, make_replay
from afterstate_rl.replay.log import ChunkId, LoggedReplay, ReplayLog
from afterstate_rl.replay.rate_limiter import SampleToInsertRatio
from afterstate_rl.run.checkpoint import list_checkpoints
from afterstate_rl.run.config import RunConfig


@ray.remote(num_cpus=REPLAY_CPUS)  # the share actor_table plans with (the runtime passes it again)
class ReplayActor:
    """The run's replay (the task kind's storage) behind Ray, with a per-learner samples-per-insert
    rate limiter and a write-ahead log (replay_log) that makes a restart lose nothing.

    Async: an insert or sample that the limiter refuses waits on a condition without blocking
    the actor, so the other side's calls still get through and release it.
    """

    def __init__(self, config: RunConfig, consumers: tuple[str, ...], run_dir: str, shard: int = 0) -> None:
        kind = task_kind(config.task, config.runtime.seed)
        storage = kind.storage(config.ray_plan.envs_per_worker)
        self.run_dir = Path(run_dir)
        self.shard = replay_shards(config)[shard]  # its workers' share of the run: all of it with one shard
        try:
            self.log = ReplayLog(self.run_dir / self.shard.log_folder) if config.ray.replay_log else None
        except OSError as exc:
            raise ResourceError(f"the replay actor on node {ray.get_runtime_context().get_node_id()} cannot write the run "
                                f"folder {run_dir} ({exc}); give a run folder every node of the cluster reaches") from None
        # A fresh start, a restart after a crash or a resume: the newest snapshot that loads,
        # then every logged chunk inserted after it.
        self.replay = LoggedReplay.restore(self.shard.snapshot_folders(list_checkpoints(self.run_dir)),
                                           lambda: make_replay(storage, self.shard.capacity), lambda path: load_replay(path, storage), self.log)
        self.buffer = self.replay.buffer
        self.min_size = self.shard.min_size
        self.limiter = None
        self.spi = 0.0
        if config.ray_plan.limiter is not None:
            self.spi, tolerance = config.ray_plan.limiter
            self.limiter = SampleToInsertRatio(self.spi, self.min_size, tolerance, consumers, inserts=self.buffer.inserted)
            self.limiter.samples = {c: self._balanced() for c in consumers}  # a restored buffer owes nothing
        self.samples = {c: 0 for c in consumers}
        self.consumer_updates: dict[str, int] = {}  # each learner's update count at its latest sample call
        self.rng = np.random.default_rng([config.runtime.seed, shard, os.getpid() if was_reconstructed() else 0])
        self.waited = {"insert": 0.0, "sample": 0.0}
        self.clock = Clock()
        self._cond: asyncio.Condition | None = None

    def _balanced(self) -> int:
        return int(max(0, self.buffer.inserted - self.min_size) * self.spi)

    def _condition(self) -> asyncio.Condition:
        if self._cond is None:  # created lazily: it must belong to the actor's event loop
            self._cond = asyncio.Condition()
        return self._cond

    def register(self, source: int) -> dict[str, int]:
        """A (re)started env worker's new epoch for its chunk ids, what the replay holds from it, and
        the shard's share of the run's steps and warm-up (its whole with one shard)."""
        sources = self.replay.sources
        return {"epoch": sources.next_epoch(source), "inserted": self.buffer.inserted,
                "inserted_from_source": sources.counts.get(source, 0),
                "total_steps": self.shard.total_steps, "warmup_steps": self.shard.warmup_steps}

    def rebase(self, consumer: str) -> None:
        """A restarted learner resumes from an older state: its sample count restarts from what
        the inserts so far owe, so the updates it lost do not hold it back."""
        if self.limiter is not None:
            self.limiter.samples[consumer] = self._balanced()

    async def insert(self, chunk: Chunk, chunk_id: tuple[int, int, int]) -> int:
        """Log and store a chunk (once: a chunk id already applied is dropped), waiting while the
        limiter says the learners are too far behind. Returns the number of transitions ever inserted."""
        cid = ChunkId(*chunk_id)
        n = len(chunk)
        cond = self._condition()
        start = time.perf_counter()
        async with cond:
            await cond.wait_for(lambda: self.limiter is None or self.limiter.can_insert(n, len(self.buffer)))
            begun = time.perf_counter()
            self.waited["insert"] += begun - start
            if not self.replay.insert(cid, chunk):
                return self.buffer.inserted
            if self.limiter is not None:
                self.limiter.inserts += n
            cond.notify_all()
        self.clock.busy += time.perf_counter() - begun
        return self.buffer.inserted

    def _finished_share(self) -> bool:
        """A shard of several whose workers collected its share: its limiter holds sampling no more,
        so a learner waiting on it does not hold back the shards still collecting theirs."""
        return self.shard.count > 1 and self.buffer.inserted >= self.shard.total_steps

    async def sample(self, consumer: str, batch_size: int, num_batches: int, updates: int | None = None) -> tuple[Batch, int]:
        """(`num_batches` uniform batches stacked, shaped (num_batches, batch_size, ...); the replay's
        size after it). `updates`: the consumer's update count so far (what a restart of it is
        measured against)."""
        if updates is not None:
            self.consumer_updates[consumer] = updates
        n = batch_size * num_batches
        cond = self._condition()
        start = time.perf_counter()
        async with cond:
            if self.limiter is None:
                await cond.wait_for(lambda: len(self.buffer) >= self.min_size)
            else:
                await cond.wait_for(lambda: self.limiter.can_sample(consumer, n, len(self.buffer))
                                    or (self._finished_share() and len(self.buffer) >= self.min_size))
                self.limiter.samples[consumer] += n
            begun = time.perf_counter()
            self.waited["sample"] += begun - start
            self.samples[consumer] += n
            cond.notify_all()
        batch = self.buffer.sample(batch_size, self.rng, num_batches)
        self.clock.busy += time.perf_counter() - begun
        return batch, len(self.buffer)

    def contents(self, at_least: int) -> tuple[int, dict[str, np.ndarray] | None]:
        """(transitions ever inserted, every filled row by field once `at_least` transitions were
        inserted, else None): what a data model fits on. Only read."""
        return self.buffer.inserted, (self.buffer.contents() if self.buffer.inserted >= at_least else None)

    def save(self, path: str) -> int:
        """Snapshot to `path` (Arrow IPC) with the chunk ids it holds beside it, start a new log
        segment, and drop the segments every kept checkpoint already holds. Returns the
        transitions ever inserted the snapshot holds."""
        Path(path).parent.mkdir(parents=True, exist_ok=True)  # a shard's folder inside the checkpoint
        return self.replay.snapshot(Path(path), self.shard.snapshot_folders(list_checkpoints(self.run_dir)))

    def stats(self) -> dict[str, Any]:
        counted = max(0, self.buffer.inserted - self.min_size)
        return {"size": len(self.buffer), "inserted": self.buffer.inserted, "counted": counted, "samples": dict(self.samples),
                "samples_per_insert": {c: (s / counted if counted else None) for c, s in self.samples.items()},
                "inserted_by_source": dict(self.replay.sources.counts), "consumer_updates": dict(self.consumer_updates),
                "duplicates_dropped": self.replay.duplicates,
                "blocked_insert_s": self.waited["insert"], "blocked_sample_s": self.waited["sample"],
                "pid": os.getpid(), "restored_inserted": self.replay.restored_inserted, "restored_snapshot": self.replay.restored_snapshot,
                **self.clock.fractions()}
