"""The EnvWorker actor: a task kind's collector and a copy of the actor, inserting chunks into the replay.

A restarted worker recovers from what the replay holds: a new chunk-id epoch, the warm-up already
done, seeds derived from the replay's count."""

from __future__ import annotations

import collections
import os
import threading
import time
from typing import Any

import numpy as np
import ray
import torch

from afterstate_rl.distributed.actor_common import MAX_INFLIGHT, Clock, peer
from afterstate_rl.distributed.resources import WORKER_CPUS
from afterstate_rl.distributed.weight_store import Subscription
from afterstate_rl.envs import task_kind
from afterstate_rl.learners import configure_torch, make_policy
from afterstate_rl.run.config import RunConfig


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
        # Its replay's share of the run (all of it with one replay): it collects until its replay
        # holds `total_steps`, acting at random for the first `warmup_steps`.
        self.total_steps, self.warmup_steps = joined["total_steps"], joined["warmup_steps"]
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
        """Collect until its replay holds its share of `total_steps` transitions or `stop` is called."""
        configure_torch(1)  # this method's thread, not the constructor's, does the work
        steps = self.config.ray_plan.insert_chunk // self.collector.lanes
        inflight: collections.deque = collections.deque()
        while not self._stop.is_set() and self.inserted < self.total_steps:
            start = time.perf_counter()
            self._pull_weights()
            warmup = self.inserted < self.warmup_steps or self.actor_weights.version < 0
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
