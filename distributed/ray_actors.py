"""The Ray actors of the distributed runtime (DESIGN.md's data flow):

    EnvWorker ×N --chunks--> ReplayActor --batches--> Learner("model"), Learner("policy")
    Learner("model") --model weights--> Learner("policy") --actor weights--> EnvWorkers

Weights travel through a WeightStore: a publisher hands it a state dict with a version, the
store `ray.put`s it once (so the store, which outlives learner restarts, owns the object) and
consumers receive the ref and fetch it only when the version is newer than theirs.

Every actor is created with `max_restarts=-1, max_task_retries=-1`: Ray restarts a dead actor by
calling its constructor again with the same arguments and re-runs its interrupted `run` call.
Each constructor therefore recovers its own state: the replay actor from the newest replay
snapshot in the run folder, a learner from the newest full state it published, an env worker
from nothing (its transitions are already in replay).
"""

from __future__ import annotations

import asyncio
import collections
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch

from afterstate_rl.distributed.canvas_replay import CanvasReplay
from afterstate_rl.distributed.checkpoint import list_checkpoints
from afterstate_rl.distributed.config import RunConfig
from afterstate_rl.distributed.paint_runtime import canvas_replay, paint_vector, planes, planes_batch, task_images, transition_rows
from afterstate_rl.distributed.rate_limiter import SampleToInsertRatio
from afterstate_rl.distributed.replay import FieldSpec, ReplayBuffer
from afterstate_rl.envs import make_vector, real_next_obs
from afterstate_rl.learners import Policy, build

MAX_INFLIGHT = 2  # outstanding calls per producer or consumer: back-pressure, not a full object store
WEIGHT_POLL_S = 0.2  # consumers ask the WeightStore for a newer version at most this often


class NonFiniteTransitionError(RuntimeError):
    pass


def _reconstructed() -> bool:
    return ray.get_runtime_context().was_current_actor_reconstructed


@ray.remote(num_cpus=0)
class WeightStore:
    """Latest version of each named state dict, as an object-store ref owned by this actor."""

    def __init__(self) -> None:
        self._items: dict[str, tuple[int, ray.ObjectRef]] = {}

    def publish(self, name: str, version: int, state: dict) -> None:
        if name not in self._items or version > self._items[name][0]:
            self._items[name] = (version, ray.put(state))

    def get(self, name: str, have: int = -1) -> tuple[int, list[ray.ObjectRef]] | None:
        """(version, [ref]) if newer than `have`, else None. The ref is wrapped in a list so Ray
        hands over the reference instead of resolving it."""
        item = self._items.get(name)
        if item is None or item[0] <= have:
            return None
        return item[0], [item[1]]


class Subscription:
    """A consumer's view of one name in the WeightStore: asks at most every WEIGHT_POLL_S and
    returns a state dict only when a newer version than the one it holds was published."""

    def __init__(self, store: Any, name: str) -> None:
        self.store, self.name = store, name
        self.version = -1
        self._last_poll = -float("inf")

    def newer(self) -> dict | None:
        if self.version >= 0 and time.monotonic() - self._last_poll < WEIGHT_POLL_S:
            return None
        self._last_poll = time.monotonic()
        found = ray.get(self.store.get.remote(self.name, self.version))
        if found is None:
            return None
        self.version, (ref,) = found
        return ray.get(ref)


@ray.remote(num_cpus=0.25)
class ReplayActor:
    """The shared ReplayBuffer behind Ray, with a per-learner samples-per-insert rate limiter.

    Async: an insert or sample that the limiter refuses waits on a condition without blocking
    the actor, so the other side's calls still get through and release it.
    """

    def __init__(self, capacity: int, fields: FieldSpec | None, limiter: tuple[float, float] | None, min_size: int,
                 consumers: tuple[str, ...], seed: int, run_dir: str, paint_config: dict | None = None) -> None:
        """`fields` of a ReplayBuffer; or, for PaintGym, `paint_config` (the run's flat config)
        and a CanvasReplay over the run's training images, loaded here."""
        self.canvas = paint_config is not None
        if self.canvas:
            config = RunConfig.from_flat(paint_config)
            images = task_images(config.task, config.runtime.seed).train
            self.buffer = canvas_replay(config, images, config.envs_per_worker)
            load = lambda path: CanvasReplay.load(path, images)  # noqa: E731
        else:
            self.buffer = ReplayBuffer(capacity, fields)
            load = ReplayBuffer.load
        # A fresh start (or a restart after a crash) begins from the newest checkpoint's snapshot.
        snapshots = list_checkpoints(Path(run_dir))
        if snapshots:
            self.buffer = load(snapshots[-1] / "replay.arrow")
        self.restored_inserted = self.buffer.inserted
        self.min_size = min_size
        self.limiter = None
        if limiter is not None:
            spi, tolerance = limiter
            self.limiter = SampleToInsertRatio(spi, min_size, tolerance, consumers, inserts=self.buffer.inserted)
            balanced = int(max(0, self.buffer.inserted - min_size) * spi)  # a restored buffer owes nothing
            self.limiter.samples = {c: balanced for c in consumers}
        self.samples = {c: 0 for c in consumers}
        self.rng = np.random.default_rng(seed + (os.getpid() if _reconstructed() else 0))
        self.blocked = {"insert": 0.0, "sample": 0.0}
        self._cond: asyncio.Condition | None = None

    def _condition(self) -> asyncio.Condition:
        if self._cond is None:  # created lazily: it must belong to the actor's event loop
            self._cond = asyncio.Condition()
        return self._cond

    async def insert(self, rows: dict[str, np.ndarray], lanes: int | None = None, source: int = 0) -> int:
        """Store n rows, waiting while the limiter says the learners are too far behind.
        Returns the number of transitions ever inserted. (PaintGym rows come with their
        producer's `lanes` and `source`, which the canvas replay needs to store canvases once.)"""
        n = len(rows["action"])
        cond = self._condition()
        start = time.perf_counter()
        async with cond:
            await cond.wait_for(lambda: self.limiter is None or self.limiter.can_insert(n, len(self.buffer)))
            self.blocked["insert"] += time.perf_counter() - start
            if self.canvas:
                self.buffer.add(rows, lanes, source)
            else:
                self.buffer.add(rows)
            if self.limiter is not None:
                self.limiter.inserts += n
            cond.notify_all()
        return self.buffer.inserted

    async def sample(self, consumer: str, batch_size: int, num_batches: int) -> dict[str, np.ndarray]:
        """`num_batches` uniform batches, shaped (num_batches, batch_size, ...)."""
        n = batch_size * num_batches
        cond = self._condition()
        start = time.perf_counter()
        async with cond:
            if self.limiter is None:
                await cond.wait_for(lambda: len(self.buffer) >= self.min_size)
            else:
                await cond.wait_for(lambda: self.limiter.can_sample(consumer, n, len(self.buffer)))
                self.limiter.samples[consumer] += n
            self.blocked["sample"] += time.perf_counter() - start
            self.samples[consumer] += n
            cond.notify_all()
        if self.canvas:
            batches = [self.buffer.sample(batch_size, self.rng) for _ in range(num_batches)]
            return {k: np.stack([b[k] for b in batches]) for k in batches[0]}
        return self.buffer.sample(batch_size, self.rng, num_batches)

    def save(self, path: str) -> int:
        """Snapshot to `path` (Arrow IPC); returns the transitions ever inserted it holds."""
        self.buffer.save(path)
        return self.buffer.inserted

    def stats(self) -> dict[str, Any]:
        counted = max(0, self.buffer.inserted - self.min_size)
        return {"size": len(self.buffer), "inserted": self.buffer.inserted, "samples": dict(self.samples),
                "samples_per_insert": {c: (s / counted if counted else None) for c, s in self.samples.items()},
                "blocked_insert_s": self.blocked["insert"], "blocked_sample_s": self.blocked["sample"],
                "pid": os.getpid(), "restored_inserted": self.restored_inserted}


@ray.remote(num_cpus=0.25, max_concurrency=4)
class EnvWorker:
    """Steps its own vector env with the latest actor weights and ships transitions in chunks."""

    def __init__(self, flat_config: dict, index: int, replay: Any, store: Any) -> None:
        self.config = config = RunConfig.from_flat(flat_config)
        torch.set_num_threads(1)
        self.index, self.replay, self.store = index, replay, store
        # Seeds distinct per worker (and per restart), derived from the run seed.
        entropy = [config.runtime.seed, index] + ([os.getpid(), time.time_ns()] if _reconstructed() else [])
        seed = int(np.random.SeedSequence(entropy).generate_state(1)[0] % 2**31)
        self.n = config.envs_per_worker
        self.paint = config.task.is_paint
        if self.paint:
            self.env = paint_vector(config.task, self.n, task_images(config.task, config.runtime.seed).train)
            self.obs, info = self.env.reset(seed=seed)
            self.obs_target = info["target_index"]
            size = config.task.canvas_size
            obs_shape: int | tuple[int, ...] = (7, size, size)
        else:
            self.env = make_vector(config.task.env, self.n, seed, config.task.max_episode_steps)
            self.obs = self.env.reset(seed=seed)[0].astype(np.float32)
            obs_shape = int(np.prod(self.env.single_observation_space.shape))
        self.act_dim = int(np.prod(self.env.single_action_space.shape))
        self.policy = Policy(config.algo, obs_shape, self.act_dim)
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.actor_weights = Subscription(store, "actor")
        self.inserted = 0
        self.env_steps = 0
        self.blocked_s = 0.0
        self.episode_return = np.zeros(self.n)
        self._finished: list[float] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()

    def _pull_weights(self) -> None:
        state = self.actor_weights.newer()
        if state is not None:
            self.policy.actor.load_state_dict(state)

    def _count_returns(self, reward: np.ndarray, done: np.ndarray) -> None:
        self.episode_return += reward
        if done.any():
            with self._lock:
                self._finished.extend(self.episode_return[done].tolist())
            self.episode_return[done] = 0.0
        self.env_steps += self.n

    def _paint_chunk(self, steps: int, warmup: bool) -> dict[str, np.ndarray]:
        rows = []
        for _ in range(steps):
            if warmup:
                action = self.rng.uniform(-1.0, 1.0, (self.n, self.act_dim)).astype(np.float32)
            else:
                action = self.policy.act(planes(self.obs, self.config.task.episode_steps))
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            if not np.isfinite(reward).all():
                raise NonFiniteTransitionError(f"worker {self.index} emitted a non-finite reward at its env step {self.env_steps}")
            rows.append(transition_rows(self.obs, self.obs_target, action, next_obs, reward, terminated, truncated, info))
            self.obs, self.obs_target = next_obs, info["target_index"]
            self._count_returns(reward, terminated | truncated)
        return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}

    def _chunk(self) -> dict[str, np.ndarray]:
        steps = self.config.insert_chunk // self.n
        warmup = self.inserted < self.config.runtime.warmup_steps or self.actor_weights.version < 0
        if self.paint:
            return self._paint_chunk(steps, warmup)
        out = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated")}
        for _ in range(steps):
            if warmup:
                action = self.rng.uniform(-1.0, 1.0, (self.n, self.act_dim)).astype(np.float32)
            else:
                action = self.policy.act(self.obs)
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            next_obs = next_obs.astype(np.float32, copy=False)
            final_obs = real_next_obs(next_obs, terminated, truncated, info).astype(np.float32, copy=False)
            bad = ~np.isfinite(final_obs).all(1) | ~np.isfinite(next_obs).all(1) | ~np.isfinite(reward)
            if bad.any():
                raise NonFiniteTransitionError(
                    f"worker {self.index} env {int(np.flatnonzero(bad)[0])} emitted a non-finite observation or reward "
                    f"at its env step {self.env_steps}")
            for k, v in (("obs", self.obs), ("action", action), ("reward", reward), ("next_obs", final_obs), ("terminated", terminated)):
                out[k].append(v)
            self._count_returns(reward, terminated | truncated)
            self.obs = next_obs
        return {k: np.concatenate(v).astype(np.float32, copy=False) for k, v in out.items()}

    def run(self) -> int:
        """Collect until the replay holds `total_steps` transitions or `stop` is called."""
        inflight: collections.deque = collections.deque()
        while not self._stop.is_set() and self.inserted < self.config.runtime.total_steps:
            self._pull_weights()
            chunk = self._chunk()
            inflight.append(self.replay.insert.remote(chunk, self.n, self.index) if self.paint else self.replay.insert.remote(chunk))
            if len(inflight) >= MAX_INFLIGHT:
                start = time.perf_counter()
                self.inserted = ray.get(inflight.popleft())
                self.blocked_s += time.perf_counter() - start
        for ref in inflight:
            self.inserted = ray.get(ref)
        return self.env_steps

    def stop(self) -> None:
        self._stop.set()

    def stats(self) -> dict[str, Any]:
        with self._lock:
            finished, self._finished = self._finished, []
        return {"env_steps": self.env_steps, "episode_returns": finished, "blocked_s": self.blocked_s,
                "pid": os.getpid(), "node": ray.get_runtime_context().get_node_id(), "version": self.actor_weights.version}


MODEL_PARTS = ("model", "model_opt")


@ray.remote(num_cpus=0.5, max_concurrency=4)
class Learner:
    """role "model": world-model updates; role "policy": critic/actor updates with the latest model.

    Both call the Agent's `model_update` / `policy_update`, exactly as the local runtime does.
    """

    def __init__(self, role: str, flat_config: dict, obs_dim: int | tuple[int, ...], act_dim: int, replay: Any, store: Any,
                 initial_state: list | None) -> None:
        torch.set_num_threads(1)
        self.role, self.replay, self.store = role, replay, store
        self.config = config = RunConfig.from_flat(flat_config)
        torch.manual_seed(config.runtime.seed + (1 if role == "model" else 2))
        self.agent = build(config.algo, obs_dim, act_dim, config.task.spec())
        published = ray.get(store.get.remote(f"{role}_state"))
        state = ray.get(published[1][0]) if published is not None else (ray.get(initial_state[0]) if initial_state else None)
        self.version = published[0] if published is not None else 0
        if state is not None:
            self._load(state)
        self.model_weights = Subscription(store, "model")
        self.losses: dict[str, float] = {}
        self.loss_count = 0
        self.blocked_s = 0.0
        self._lock = threading.RLock()  # re-entered: run() holds it while _publish() reads state()
        self._stop = threading.Event()

    def _parts(self) -> tuple[str, ...]:
        full = self.agent.state_dict()
        if self.role == "model":
            return tuple(p for p in MODEL_PARTS if p in full)
        return tuple(p for p in full if p not in MODEL_PARTS)

    def _load(self, state: dict) -> None:
        named = {**self.agent.modules(), **self.agent.optimizers()}
        for part in self._parts():
            if part == "log_alpha":
                with torch.no_grad():
                    self.agent.log_alpha.copy_(state[part])
            elif part == "counters":
                self.agent.policy_updates = int(state[part]["policy_updates"])
                self.agent.model_updates = int(state[part]["model_updates"])
            else:
                named[part].load_state_dict(state[part])
        if self.role == "policy" and "model" in state and "model" in self.agent.modules():
            self.agent.model.load_state_dict(state["model"])

    def state(self) -> dict:
        """This learner's part of the agent's state dict (merged into checkpoints by the coordinator)."""
        with self._lock:
            full = self.agent.state_dict()
            return {p: full[p] for p in self._parts()}

    def _publish(self) -> None:
        self.version += 1
        if self.role == "model":
            self.store.publish.remote("model", self.version, self.agent.model.state_dict())
        else:
            self.store.publish.remote("actor", self.version, self.agent.actor.state_dict())
        if self.version % 10 == 0:
            self.store.publish.remote(f"{self.role}_state", self.version, self.state())

    def _pull_model(self) -> None:
        state = self.model_weights.newer()
        if state is not None:
            self.agent.model.load_state_dict(state)

    def run(self) -> int:
        rt, batch_size = self.config.runtime, self.config.algo.batch_size
        pulls_model = self.role == "policy" and "model" in self.agent.modules()
        update = self.agent.model_update if self.role == "model" else self.agent.policy_update
        if self.role == "policy":
            self._publish()  # env workers act with this learner's actor from the start
        pending = self.replay.sample.remote(self.role, batch_size, rt.sample_batches)
        while not self._stop.is_set():
            start = time.perf_counter()
            ready, _ = ray.wait([pending], timeout=1.0)
            if not ready:
                continue
            batches = ray.get(pending)
            self.blocked_s += time.perf_counter() - start
            pending = self.replay.sample.remote(self.role, batch_size, rt.sample_batches)  # prefetch the next
            if pulls_model:
                self._pull_model()
            with self._lock:
                for i in range(rt.sample_batches):
                    if self.config.task.is_paint:
                        metrics = update(planes_batch({k: v[i] for k, v in batches.items()}, self.config.task.episode_steps))
                    else:
                        metrics = update({k: torch.from_numpy(v[i].copy()) for k, v in batches.items()})
                    for k, v in metrics.items():
                        self.losses[k] = self.losses.get(k, 0.0) + float(v)
                    self.loss_count += 1
                    if self.updates % rt.publish_every == 0:
                        self._publish()
        return self.updates

    @property
    def updates(self) -> int:
        return self.agent.model_updates if self.role == "model" else self.agent.policy_updates

    def stop(self) -> None:
        self._stop.set()

    def stats(self) -> dict[str, Any]:
        with self._lock:
            losses = {k: v / self.loss_count for k, v in self.losses.items()} if self.loss_count else {}
            self.losses, self.loss_count = {}, 0
            return {"updates": self.updates, "losses": losses, "blocked_s": self.blocked_s, "pid": os.getpid(),
                    "version": self.version}
