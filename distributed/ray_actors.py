"""The Ray actors of the distributed runtime (README, Architecture: the data flow), each a thin wrapper around
the same objects the local runtime composes:

    EnvWorker ×N (a TaskKind collector) --Chunks--> ReplayActor (a replay) --Batches--> LearnerActor ×2
    model LearnerActor (ModelLearner) --model weights--> policy LearnerActor (PolicyLearner) --actor weights--> EnvWorkers

An algorithm with a data model (its spec's `data_model`: a model refitted on the whole replay that
supplies imagined transitions) has a DataModelActor in place of the model LearnerActor; it reads
the whole replay at each fit and serves the policy LearnerActor imagined batches from its buffer:

    ReplayActor --contents--> DataModelActor --imagined Batches, model weights--> policy LearnerActor

A reward the task trains alongside the agent (the task kind's `learned_reward`) lives in the policy
learner: it recomputes each sampled batch's rewards with it, steps it once per update, keeps it
in its full state (so restarts and checkpoints carry it), and publishes the weights that pay
rewards as "reward", which env workers load for the rewards they store and report.

Weights travel through a WeightStore: a publisher hands it a CPU state dict with a version (the
publisher's update count), the store `ray.put`s it once (so the store, which outlives learner
restarts, owns the object) and consumers receive the ref and fetch it only when the version is
newer than theirs.

Model freshness: the policy learner makes no update until the model learner has published a
model trained for `model_warmup_updates` updates, and before its update p it holds a model with
at least p − `max_model_lag` updates, waiting for a newer publish if need be; the lag it saw
(its updates minus its model's) is in its stats.

Every actor is created with `max_restarts=-1, max_task_retries=-1`: Ray restarts a dead actor by
calling its constructor again with the same arguments and re-runs its interrupted `run` call.
Each constructor therefore recovers its own state, and none from an object-store argument Ray
may have freed: the replay actor from the newest snapshot plus its write-ahead log (replay_log),
a learner from the newest full state in the WeightStore (every `publish_every` updates; also on
disk, for a resumed driver), an env worker from what the replay holds (a new chunk-id epoch,
the warm-up already done, seeds derived from the replay's count).
"""

from __future__ import annotations

import asyncio
import collections
import os
import warnings
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch

from afterstate_rl.distributed.resources import REPLAY_CPUS, WORKER_CPUS, ResourceError, current_learner_device
from afterstate_rl.envs import Chunk, task_kind
from afterstate_rl.learners import Batch, configure_torch, make_model_learner, make_policy, make_policy_learner
from afterstate_rl.learners.batch import FIELDS, mixed_batch
from afterstate_rl.replay.buffer import load_replay, make_replay
from afterstate_rl.replay.log import ChunkId, LoggedReplay, ReplayLog
from afterstate_rl.replay.rate_limiter import SampleToInsertRatio
from afterstate_rl.run.checkpoint import list_checkpoints, write_torch_file
from afterstate_rl.run.config import RunConfig

MAX_INFLIGHT = 2  # outstanding calls per producer or consumer: back-pressure, not a full object store
WEIGHT_POLL_S = 0.2  # consumers ask the WeightStore for a newer version at most this often
MODEL_WAIT_S = 0.002  # polling period while the policy learner waits for a fresh enough model
POLL_EMPTY_S = 0.05  # polling period while a policy learner waits for imagined rows, or a data model for replay rows


def _reconstructed() -> bool:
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
        if run_dir is not None and _reconstructed():  # the store itself was restarted: what learners had published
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


@ray.remote(num_cpus=REPLAY_CPUS)  # the share actor_table plans with (the runtime passes it again)
class ReplayActor:
    """The run's replay (the task kind's storage) behind Ray, with a per-learner samples-per-insert
    rate limiter and a write-ahead log (replay_log) that makes a restart lose nothing.

    Async: an insert or sample that the limiter refuses waits on a condition without blocking
    the actor, so the other side's calls still get through and release it.
    """

    def __init__(self, config: RunConfig, consumers: tuple[str, ...], run_dir: str) -> None:
        kind = task_kind(config.task, config.runtime.seed)
        storage = kind.storage(config.ray_plan.envs_per_worker)
        self.run_dir = Path(run_dir)
        try:
            self.log = ReplayLog(self.run_dir / "replay_log") if config.ray.replay_log else None
        except OSError as exc:
            raise ResourceError(f"the replay actor on node {ray.get_runtime_context().get_node_id()} cannot write the run "
                                f"folder {run_dir} ({exc}); give a run folder every node of the cluster reaches") from None
        # A fresh start, a restart after a crash or a resume: the newest snapshot that loads,
        # then every logged chunk inserted after it.
        self.replay = LoggedReplay.restore(list_checkpoints(self.run_dir), lambda: make_replay(storage, config.runtime.buffer_size),
                                           lambda path: load_replay(path, storage), self.log)
        self.buffer = self.replay.buffer
        self.min_size = config.ray_plan.min_replay_size
        self.limiter = None
        self.spi = 0.0
        if config.ray_plan.limiter is not None:
            self.spi, tolerance = config.ray_plan.limiter
            self.limiter = SampleToInsertRatio(self.spi, self.min_size, tolerance, consumers, inserts=self.buffer.inserted)
            self.limiter.samples = {c: self._balanced() for c in consumers}  # a restored buffer owes nothing
        self.samples = {c: 0 for c in consumers}
        self.consumer_updates: dict[str, int] = {}  # each learner's update count at its latest sample call
        self.rng = np.random.default_rng(config.runtime.seed + (os.getpid() if _reconstructed() else 0))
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
        """A (re)started env worker's new epoch for its chunk ids, and what the replay holds from it."""
        sources = self.replay.sources
        return {"epoch": sources.next_epoch(source), "inserted": self.buffer.inserted,
                "inserted_from_source": sources.counts.get(source, 0)}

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

    async def sample(self, consumer: str, batch_size: int, num_batches: int, updates: int | None = None) -> Batch:
        """`num_batches` uniform batches stacked, shaped (num_batches, batch_size, ...). `updates`:
        the consumer's update count so far (what a restart of it is measured against)."""
        if updates is not None:
            self.consumer_updates[consumer] = updates
        n = batch_size * num_batches
        cond = self._condition()
        start = time.perf_counter()
        async with cond:
            if self.limiter is None:
                await cond.wait_for(lambda: len(self.buffer) >= self.min_size)
            else:
                await cond.wait_for(lambda: self.limiter.can_sample(consumer, n, len(self.buffer)))
                self.limiter.samples[consumer] += n
            begun = time.perf_counter()
            self.waited["sample"] += begun - start
            self.samples[consumer] += n
            cond.notify_all()
        batch = self.buffer.sample(batch_size, self.rng, num_batches)
        self.clock.busy += time.perf_counter() - begun
        return batch

    def contents(self, at_least: int) -> tuple[int, dict[str, np.ndarray] | None]:
        """(transitions ever inserted, every filled row by field once `at_least` transitions were
        inserted, else None): what a data model fits on. Only read."""
        return self.buffer.inserted, (self.buffer.contents() if self.buffer.inserted >= at_least else None)

    def save(self, path: str) -> int:
        """Snapshot to `path` (Arrow IPC) with the chunk ids it holds beside it, start a new log
        segment, and drop the segments every kept checkpoint already holds. Returns the
        transitions ever inserted the snapshot holds."""
        return self.replay.snapshot(Path(path), list_checkpoints(self.run_dir))

    def stats(self) -> dict[str, Any]:
        counted = max(0, self.buffer.inserted - self.min_size)
        return {"size": len(self.buffer), "inserted": self.buffer.inserted, "samples": dict(self.samples),
                "samples_per_insert": {c: (s / counted if counted else None) for c, s in self.samples.items()},
                "inserted_by_source": dict(self.replay.sources.counts), "consumer_updates": dict(self.consumer_updates),
                "duplicates_dropped": self.replay.duplicates,
                "blocked_insert_s": self.waited["insert"], "blocked_sample_s": self.waited["sample"],
                "pid": os.getpid(), "restored_inserted": self.replay.restored_inserted, "restored_snapshot": self.replay.restored_snapshot,
                **self.clock.fractions()}


@ray.remote(num_cpus=WORKER_CPUS, max_concurrency=4)
class EnvWorker:
    """Collects with its task kind's collector and the latest actor weights; ships Chunks."""

    def __init__(self, config: RunConfig, index: int, replay: Any, store: Any) -> None:
        self.config = config
        configure_torch(1)
        self.index, self.replay, self.store = index, peer(replay), peer(store)
        # What the replay holds decides where this worker starts: a resumed or restarted worker
        # skips the warm-up already done and, seeded by the run seed, its index and that count,
        # collects new episodes (not the ones its predecessor collected).
        joined = ray.get(self.replay.register.remote(index))
        self.epoch, self.seq = joined["epoch"], 0
        self.inserted = joined["inserted"]
        self.inserted_base = joined["inserted_from_source"]  # what earlier incarnations of this worker inserted
        self.acknowledged = 0  # transitions of this incarnation the replay confirmed
        seed = int(np.random.SeedSequence([config.runtime.seed, index, joined["inserted"], self.epoch]).generate_state(1)[0] % 2**31)
        kind = task_kind(config.task, config.runtime.seed)
        self.collector = kind.collector(kind.make_vector(config.ray_plan.envs_per_worker, seed), seed, source=index)
        self.policy = make_policy(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
        torch.manual_seed(seed)
        self.actor_weights = Subscription(self.store, "actor")
        self.reward = kind.learned_reward()  # the envs' own learned reward, loaded as the policy learner publishes it
        self.reward_weights = Subscription(self.store, "reward") if self.reward is not None else None
        self.clock = Clock()
        self._lock = threading.Lock()
        self._finished: list[float] = []
        self._stop = threading.Event()

    def _pull_weights(self) -> None:
        state = self.actor_weights.newer()
        if state is not None:
            self.policy.actor.load_state_dict(state)
        if self.reward_weights is not None and (state := self.reward_weights.newer()) is not None:
            self.reward.load_weights(state)

    def run(self) -> int:
        """Collect until the replay holds `total_steps` transitions or `stop` is called."""
        configure_torch(1)  # this method's thread, not the constructor's, does the work
        steps = self.config.ray_plan.insert_chunk // self.collector.lanes
        inflight: collections.deque = collections.deque()
        while not self._stop.is_set() and self.inserted < self.config.runtime.total_steps:
            start = time.perf_counter()
            self._pull_weights()
            warmup = self.inserted < self.config.runtime.warmup_steps or self.actor_weights.version < 0
            chunk = self.collector.collect(None if warmup else self.policy.act, steps)
            with self._lock:
                self._finished.extend(self.collector.pop_returns())
            inflight.append((self.replay.insert.remote(chunk, (self.index, self.epoch, self.seq)), len(chunk)))
            self.seq += 1
            self.clock.busy += time.perf_counter() - start
            if len(inflight) >= MAX_INFLIGHT:
                start = time.perf_counter()
                self._acknowledge(*inflight.popleft())
                self.clock.blocked += time.perf_counter() - start
        for ref, n in inflight:
            self._acknowledge(ref, n)
        return self.collector.env_steps

    def _acknowledge(self, ref: ray.ObjectRef, n: int) -> None:
        self.inserted = ray.get(ref)
        self.acknowledged += n  # the replay holds these n: it logged them before replying

    def stop(self) -> None:
        self._stop.set()

    def stats(self) -> dict[str, Any]:
        with self._lock:
            finished, self._finished = self._finished, []
        return {"env_steps": self.collector.env_steps, "epoch": self.epoch, "collected_total": self.inserted_base + self.collector.env_steps,
                "inserted_base": self.inserted_base, "acknowledged_total": self.inserted_base + self.acknowledged, "episode_returns": finished, "pid": os.getpid(),
                "node": ray.get_runtime_context().get_node_id(), "version": self.actor_weights.version,
                "reward_version": self.reward_weights.version if self.reward_weights is not None else None, **self.clock.fractions()}


@ray.remote(num_cpus=0.5, max_concurrency=4)  # the runtime gives each learner its <role>_learner_cpus
class LearnerActor:
    """One learner (a ModelLearner or a PolicyLearner) on the device Ray assigned it: sample,
    update, publish. `role` ("model" or "policy") picks the learner once, here."""

    def __init__(self, role: str, config: RunConfig, replay: Any, store: Any, model_learner: Any = None) -> None:
        configure_torch(1)
        self.role, self.replay, self.store = role, peer(replay), peer(store)
        # With a data model, each real batch is mixed with imagined rows sampled from the data
        # model actor's buffer (learners.batch.mixed_batch), as the agent does in one process.
        self.model_learner = None if model_learner is None else peer(model_learner)
        self.config = config
        self.device = current_learner_device(role)
        torch.manual_seed(config.runtime.seed + (1 if role == "model" else 2))
        kind = task_kind(config.task, config.runtime.seed)
        make = make_model_learner if role == "model" else make_policy_learner
        self.learner = make(config.algo, kind.obs_shape, kind.act_dim, kind.spec, self.device)
        # The learned reward (None for most tasks) shares its discriminator with kind.spec's
        # transition reward, so the agent's imagined rewards read the same weights.
        self.reward = kind.learned_reward() if role == "policy" else None
        rt = config.ray
        self.publish_every = rt.model_publish_every if role == "model" else rt.publish_every
        self.state_every = rt.publish_every  # updates between two full-state publications: at most this many are lost in a restart
        self.model_warmup, self.max_model_lag = config.ray_plan.model_warmup, rt.max_model_lag
        # The starting state comes from the store, which owns it (the coordinator published a
        # resumed checkpoint's there), never from a constructor argument Ray may have freed.
        published = ray.get(self.store.get.remote(f"{role}_state"))
        if published is not None:
            self._load_state(ray.get(published[1][0]))
        self.restored_updates = self.learner.updates
        self.lost_updates: tuple[int, int] | None = None
        if _reconstructed():  # what the previous incarnation did past the state restored here
            known = ray.get(self.replay.stats.remote())["consumer_updates"].get(role, self.restored_updates)
            self.lost_updates = (max(0, known - self.restored_updates), max(0, known - self.restored_updates) + rt.sample_batches)
            # The count goes on from the most the dead incarnation can have done: it counts updates
            # made (the lost ones included) and never goes back, and this learner's next
            # publications are newer than any of its predecessor's.
            self.learner.updates = self.restored_updates + self.lost_updates[1]
            self.replay.rebase.remote(role)
        self.model_weights = Subscription(self.store, "model") if "model" in self.learner.needs else None
        self.real_rows = config.algo.real_rows  # the rest of a batch is imagined, with a data model
        self.model_version = -1  # model updates of the model the policy learner imagines with
        self.lag_sum, self.lag_count, self.lag_max = 0, 0, 0
        self.losses: dict[str, float] = {}
        self.loss_count = 0
        self.clock = Clock()
        self.update_cpu_s = 0.0  # CPU time of this learner's updates (against busy wall time: was it descheduled?)
        self._lock = threading.RLock()  # re-entered: run() holds it while _publish() reads state_dict()
        self._stop = threading.Event()

    def _full_state(self) -> dict:
        """The learner's state dict, with the learned reward's under "reward" when there is one."""
        state = self.learner.state_dict()
        if self.reward is not None:
            state["reward"] = self.reward.state_dict()
        return state

    def _load_state(self, state: dict) -> None:
        if self.reward is not None:
            self.reward.load_state_dict(state["reward"])
        self.learner.load_state_dict({k: v for k, v in state.items() if k != "reward"})

    def _publish(self) -> None:
        version = self.learner.updates
        self.store.publish.remote(self.learner.publishes, version, to_cpu(self.learner.weights()))
        if self.reward is not None:
            self.store.publish.remote("reward", version, to_cpu(self.reward.weights()))
        if version % self.state_every == 0:
            self.store.publish.remote(f"{self.role}_state", version, to_cpu(self._full_state()))

    def _take_model(self, force: bool) -> None:
        state = self.model_weights.newer(force)
        if state is not None:
            self.learner.load_model(state)
            self.model_version = self.model_weights.version

    def _fresh_model(self) -> bool:
        """Hold a model with at least max(model_warmup, updates + 1 − max_model_lag) updates before
        the next policy update, waiting for the model learner if need be; False if stopped.
        A data model is refit every so many env steps, not per policy update: any fitted one
        will do, the newest published is taken as it comes and no lag is counted."""
        refitted = self.model_learner is not None
        needed = 1 if refitted else max(self.model_warmup, self.learner.updates + 1 - self.max_model_lag)
        self._take_model(force=False)
        start = time.perf_counter()
        while self.model_version < needed:
            if self._stop.is_set():
                return False
            self._take_model(force=True)
            if self.model_version < needed:
                time.sleep(MODEL_WAIT_S)
        self.clock.blocked += time.perf_counter() - start
        if not refitted:
            lag = self.learner.updates + 1 - self.model_version
            self.lag_sum, self.lag_count, self.lag_max = self.lag_sum + lag, self.lag_count + 1, max(self.lag_max, lag)
        return True

    def _sample_imagined(self) -> Any:
        """A ref to sample_batches stacked batches of imagined rows (with a data model), or None."""
        if self.model_learner is None:
            return None
        imagined_rows = self.config.algo.batch_size - self.real_rows
        return self.model_learner.sample_imagined.remote(imagined_rows, self.config.ray.sample_batches)

    def _imagined(self, ref: Any) -> list[Batch | None] | None:
        """The imagined batches of `ref` (one None per real batch without a data model), waiting while
        the data model's buffer is empty (before its first rollout, or after a restart that lost
        it); None if stopped meanwhile."""
        k = self.config.ray.sample_batches
        if ref is None:
            return [None] * k
        start = time.perf_counter()
        stacked = ray.get(ref)
        while stacked is None:
            if self._stop.is_set():
                return None
            time.sleep(POLL_EMPTY_S)
            stacked = ray.get(self._sample_imagined())
        self.clock.blocked += time.perf_counter() - start
        return [b.to(self.device) for b in stacked.unstack()]

    def run(self) -> int:
        configure_torch(1)  # this method's thread, not the constructor's, does the work
        rt, batch_size = self.config.ray, self.config.algo.batch_size
        if self.learner.publishes == "actor":
            self._publish()  # env workers act with this learner's actor from the start
        pending = self.replay.sample.remote(self.role, batch_size, rt.sample_batches, self.learner.updates)
        pending_imagined = self._sample_imagined()
        while not self._stop.is_set():
            start = time.perf_counter()
            ready, _ = ray.wait([pending], timeout=1.0)
            if not ready:
                self.clock.blocked += time.perf_counter() - start
                continue
            batches = ray.get(pending)
            self.clock.blocked += time.perf_counter() - start
            imagined = self._imagined(pending_imagined)
            if imagined is None:
                return self.learner.updates
            # prefetch the next
            pending = self.replay.sample.remote(self.role, batch_size, rt.sample_batches, self.learner.updates)
            pending_imagined = self._sample_imagined()
            for batch, imagined_batch in zip(batches.unstack(), imagined):
                if self.model_weights is not None and not self._fresh_model():
                    return self.learner.updates
                start, cpu_start = time.perf_counter(), time.thread_time()
                if imagined_batch is not None:
                    batch = mixed_batch(batch.to(self.device), imagined_batch, self.real_rows)
                with self._lock:
                    if self.reward is not None:  # the rewards as the current discriminator pays them, then its own step
                        metrics = self.reward.train_with(self.learner.update, batch.to(self.device))
                    else:
                        metrics = self.learner.update(batch)
                    self.update_cpu_s += time.thread_time() - cpu_start
                    for k, v in metrics.items():
                        self.losses[k] = self.losses.get(k, 0.0) + float(v)
                    self.loss_count += 1
                    if self.learner.updates % self.publish_every == 0 or self.learner.updates % self.state_every == 0:
                        self._publish()
                self.clock.busy += time.perf_counter() - start
        return self.learner.updates

    def state(self) -> dict:
        """This learner's state dict, the learned reward's under "reward" (merged into checkpoints by the coordinator)."""
        with self._lock:
            return to_cpu(self._full_state())

    def reward_state(self) -> dict | None:
        """The learned reward's state dict as of now (what the driver evaluates with), or None."""
        with self._lock:
            return None if self.reward is None else to_cpu(self.reward.state_dict())

    def current_weights(self) -> tuple[int, dict]:
        """(updates, the weights it publishes) as of now, not as of its last publication."""
        with self._lock:
            return self.learner.updates, to_cpu(self.learner.weights())

    def stop(self) -> None:
        self._stop.set()

    def stats(self) -> dict[str, Any]:
        with self._lock:
            losses = {k: v / self.loss_count for k, v in self.losses.items()} if self.loss_count else {}
            self.losses, self.loss_count = {}, 0
            lag = {}
            if self.model_weights is not None:
                lag = {"model_lag_mean": self.lag_sum / self.lag_count if self.lag_count else None,
                       "model_lag_max": self.lag_max if self.lag_count else None, "model_version": self.model_version}
                self.lag_sum, self.lag_count, self.lag_max = 0, 0, 0
            return {"updates": self.learner.updates, "losses": losses, "pid": os.getpid(), "version": self.learner.updates,
                    "restored_updates": self.restored_updates, "lost_updates": self.lost_updates,
                    "update_cpu_s": self.update_cpu_s,
                    "device": self.device, "node": ray.get_runtime_context().get_node_id(), **lag, **self.clock.fractions()}


@ray.remote(num_cpus=0.5, max_concurrency=4)  # the runtime gives it model_learner_cpus
class DataModelActor:
    """An algorithm's data model (learners.algorithms.spec.DataModel) on the device Ray assigned it.

    Each time the replay holds the transitions of its next fit (`next_fit_at`; the first time:
    the warm-up) it fits on the whole replay, rolls out from its states with the newest actor the
    policy learner published, and adds the rows to its buffer. The policy learner samples that
    buffer (`sample_imagined`) while this actor fits, so the policy updates run beside the fits
    instead of waiting for them (in one process collecting and updating stop during a fit). What
    that changes: the rollouts of a fit start from the replay and the actor of the moment its fit
    began, and a slow fit lets the policy learner go on with older imagined rows;
    `model_fit_lag_env_steps` in its stats says by how much.

    After each fit it publishes its weights as "model" (an afterstate critic imagines with them)
    and its full state, buffer included, as "model_state": a restart resumes from there, and
    `state()` (checkpoints) is that state, as of the last finished fit.
    """

    def __init__(self, config: RunConfig, replay: Any, store: Any) -> None:
        configure_torch(1)
        self.replay, self.store = peer(replay), peer(store)
        self.config = config
        self.device = current_learner_device("model")
        torch.manual_seed(config.runtime.seed + 1)
        kind = task_kind(config.task, config.runtime.seed)
        self.policy = make_policy(config.algo, kind.obs_shape, kind.act_dim, kind.spec, self.device)  # rolls out with the published actor
        self.learner = config.algo.spec.data_model(config.algo, kind.obs_shape[0], kind.act_dim, kind.spec, self.policy.actor, self.device)
        published = ray.get(self.store.get.remote("model_state"))
        if published is not None:
            self.learner.load_state_dict(ray.get(published[1][0]))
        self.restored_updates = self.learner.updates
        self._lock = threading.Lock()  # what _keep sets: the newest fit's state, metrics and counts
        self._keep(to_cpu(self.learner.state_dict()), {})
        self.actor_weights = Subscription(self.store, "actor")
        self.min_size = config.ray_plan.min_replay_size
        self.inserted = 0  # transitions in the replay at its latest poll
        self.clock = Clock()
        self.update_cpu_s = 0.0
        self._stop = threading.Event()

    def _keep(self, snapshot: dict, metrics: dict[str, float]) -> None:
        """The state and counts as of the newest finished fit: what checkpoints and stats report."""
        with self._lock:
            self.snapshot, self.losses = snapshot, metrics  # the fit's metrics describe the model in use until the next fit
            self.fitted = {"updates": self.learner.updates, "fits": self.learner.fits, "trained_at": self.learner.trained_at}

    def run(self) -> int:
        configure_torch(1)  # this method's thread, not the constructor's, does the work
        if self.learner.trained_at >= 0:  # a resumed or restarted model: a policy learner that imagines with it has it from the start
            self.store.publish.remote("model", self.learner.updates, to_cpu(self.learner.weights()))
        while not self._stop.is_set():
            start = time.perf_counter()
            self.inserted, contents = ray.get(self.replay.contents.remote(self.learner.next_fit_at(self.min_size)))
            if contents is None or self._newest_actor() < 0:  # not due, or no actor published yet
                time.sleep(POLL_EMPTY_S)
                self.clock.blocked += time.perf_counter() - start
                continue
            begun, cpu_start = time.perf_counter(), time.thread_time()
            self.clock.blocked += begun - start
            metrics = self.learner.fit_and_rollout(contents, self.inserted)
            snapshot = to_cpu(self.learner.state_dict())
            version = self.learner.updates
            self.store.publish.remote("model", version, to_cpu(self.learner.weights()))
            self.store.publish.remote("model_state", version, snapshot)
            self._keep(snapshot, metrics)
            self.update_cpu_s += time.thread_time() - cpu_start
            self.clock.busy += time.perf_counter() - begun
        return self.learner.updates

    def _newest_actor(self) -> int:
        state = self.actor_weights.newer(force=True)
        if state is not None:
            self.policy.actor.load_state_dict(state)
        return self.actor_weights.version

    def sample_imagined(self, rows: int, num_batches: int) -> Batch | None:
        """`num_batches` batches of `rows` imagined transitions, stacked (num_batches, rows, ...)
        on the CPU; None while the buffer is empty."""
        batch = self.learner.sample(rows * num_batches)
        if batch is None:
            return None
        return Batch(*(getattr(batch, f).reshape(num_batches, rows, *getattr(batch, f).shape[1:]).cpu() for f in FIELDS))

    def state(self) -> dict:
        """The state as of the last finished fit (or as restored), buffer included."""
        with self._lock:
            return self.snapshot

    def stop(self) -> None:
        self._stop.set()

    def stats(self) -> dict[str, Any]:
        with self._lock:  # counted as of the last finished fit, which is what a restart resumes from
            losses, fitted = dict(self.losses), dict(self.fitted)
        trained_at = fitted["trained_at"]
        return {"updates": fitted["updates"], "fits": fitted["fits"], "losses": losses, "pid": os.getpid(),
                "version": fitted["updates"], "restored_updates": self.restored_updates, "lost_updates": None,
                "update_cpu_s": self.update_cpu_s, "model_fit_lag_env_steps": (self.inserted - trained_at) if trained_at >= 0 else None,
                "device": self.device, "node": ray.get_runtime_context().get_node_id(), **self.clock.fractions()}


# ----- the run's actors, in one table -----------------------------------------------------------
@dataclass(frozen=True)
class ActorEntry:
    """One actor of a Ray-runtime run, as start, stop, restart detection, events and the
    resource checks know it.

    name: as errors, events and resource checks say it ("weight store", "replay", "model
        learner", "policy learner", "env worker <i>").
    kind: "store", "replay", "learner" or "worker": the group it starts and stops with.
    actor_class: the @ray.remote class; args: its constructor's arguments (peers by their Ray
        name, never a handle: a restart calls the constructor again with them).
    request: Ray resources in units, e.g. {"CPU": 0.25} or a learner's {"CPU": 0.5, "GPU": 1}.
    on_driver_node: pinned to the driver's node (the replay restores from the run folder's
        snapshots there; the weight store writes the learners' states there).
    """

    name: str
    kind: str
    actor_class: Any = field(repr=False)
    args: tuple = field(repr=False)
    request: dict[str, float]
    on_driver_node: bool

    @property
    def role(self) -> str:
        """A learner's role ("model" or "policy"); "" for the others."""
        return self.name.split()[0] if self.kind == "learner" else ""


def actor_name(run_id: str, name: str) -> str:
    """The Ray name of a run's actor (ray.get_actor finds it): unique to the run, as a sweep runs several on one cluster."""
    return f"afterstate-{run_id}-{name.replace(' ', '-')}"


def actor_table(config: RunConfig, run_dir: str = "", run_id: str = "run") -> list[ActorEntry]:
    """Every actor of a Ray-runtime run of `config`, in the order they start: the weight store,
    the replay, the learners (a data model's actor before the policy learner that samples its
    buffer), the env workers. `run_dir` and `run_id` only fill the constructors' arguments."""
    rt, algo = config.ray, config.algo
    peer_of = {role: actor_name(run_id, name) for role, name in (("store", "weight store"), ("replay", "replay"), ("model", "model learner"))}
    roles = ("model", "policy") if algo.has_model_learner else ("policy",)
    data_model = algo.spec.data_model is not None
    consumers = ("policy",) if data_model else roles  # a data model reads the whole replay at each fit, outside the limiter
    table = [ActorEntry("weight store", "store", WeightStore, (run_dir,), {}, True),
             ActorEntry("replay", "replay", ReplayActor, (config, consumers, run_dir), {"CPU": REPLAY_CPUS}, True)]
    for role in roles:
        request = {"CPU": getattr(rt, f"{role}_learner_cpus"), "GPU": getattr(rt, f"{role}_learner_gpus")}
        if role == "model" and data_model:
            cls, args = DataModelActor, (config, peer_of["replay"], peer_of["store"])
        else:
            cls, args = LearnerActor, (role, config, peer_of["replay"], peer_of["store"], *((peer_of["model"],) if data_model else ()))
        table.append(ActorEntry(f"{role} learner", "learner", cls, args, request, False))
    worker = {"CPU": WORKER_CPUS, **({rt.worker_resource: 1.0} if rt.worker_resource else {})}
    table += [ActorEntry(f"env worker {i}", "worker", EnvWorker, (config, i, peer_of["replay"], peer_of["store"]), dict(worker), False)
              for i in range(rt.num_workers)]
    return table


def actor_requests(config: RunConfig) -> dict[str, dict[str, float]]:
    """Every actor's Ray resource request in a Ray-runtime run of `config`, by name (actor_table):
    "env worker <i>" ({"CPU": 0.25} and one unit of `worker_resource` if set), "replay"
    ({"CPU": 0.25}), "<role> learner" (`<role>_learner_cpus`, `<role>_learner_gpus`; the model
    learner only for algorithms with learned models or a data model); the weight store asks for nothing."""
    return {e.name: dict(e.request) for e in actor_table(config) if e.request}


def driver_node_actors(config: RunConfig) -> tuple[str, ...]:
    """The names of the actors pinned to the driver's node."""
    return tuple(e.name for e in actor_table(config) if e.on_driver_node)

