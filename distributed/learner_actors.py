"""The learner actors: LearnerActor (a model or policy learner) and DataModelActor (an
algorithm's data model: refitted on the whole replay, it serves imagined batches).

Model freshness: the policy learner makes no update until the model learner has published a
model trained for `model_warmup_updates` updates, and before its update p it holds a model with
at least p − `max_model_lag` updates, waiting for a newer publish if need be; the lag it saw
(its updates minus its model's) is in its stats. A learner restarts from the newest full state
in the WeightStore (every `publish_every` updates; also on disk, for a resumed driver)."""

from __future__ import annotations

import os
import threading
import time
from typing import Any

import ray
import torch

from afterstate_rl.distributed.actor_common import MODEL_WAIT_S, POLL_EMPTY_S, Clock, peer, to_cpu, was_reconstructed
from afterstate_rl.distributed.replay_shards import ReplayClient
from afterstate_rl.distributed.resources import current_learner_device
from afterstate_rl.distributed.weight_store import Subscription
from afterstate_rl.envs import task_kind
from afterstate_rl.learners import Batch, configure_torch, make_model_learner, make_policy, make_policy_learner
from afterstate_rl.learners.batch import FIELDS, mixed_batch
from afterstate_rl.run.config import RunConfig


def reward_owner(config: RunConfig) -> str:
    """The learner role that trains a task's learned reward (the task kind's `learned_reward`, a
    WGAN discriminator, say): the model learner where a LearnerActor holds one (the reward's step
    beside the model's, so the policy learner's update stays the agent's alone), else the policy
    learner."""
    algo = config.algo
    return "model" if algo.has_model_learner and algo.spec.data_model is None else "policy"


@ray.remote(num_cpus=0.5, max_concurrency=4)  # the runtime gives each learner its <role>_learner_cpus
class LearnerActor:
    """One learner (a ModelLearner or a PolicyLearner) on the device Ray assigned it: sample,
    update, publish. `role` ("model" or "policy") picks the learner once, here."""

    def __init__(self, role: str, config: RunConfig, replay: Any, store: Any, model_learner: Any = None) -> None:
        configure_torch(1)
        self.role, self.replay, self.store = role, ReplayClient(replay, config.runtime.seed + (11 if role == "model" else 12)), peer(store)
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
        # transition reward, so the agent's imagined rewards read the same weights. One learner
        # trains it (reward_owner); the policy learner of a run whose model learner owns it reads
        # the target weights the owner publishes.
        self.reward = kind.learned_reward()
        self.owns_reward = self.reward is not None and reward_owner(config) == role
        self.reward_weights = Subscription(self.store, "reward") if self.reward is not None and not self.owns_reward else None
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
        if was_reconstructed():  # what the previous incarnation did past the state restored here
            known = self.replay.consumer_updates(role, self.restored_updates)
            self.lost_updates = (max(0, known - self.restored_updates), max(0, known - self.restored_updates) + rt.sample_batches)
            # The count goes on from the most the dead incarnation can have done: it counts updates
            # made (the lost ones included) and never goes back, and this learner's next
            # publications are newer than any of its predecessor's.
            self.learner.updates = self.restored_updates + self.lost_updates[1]
            self.replay.rebase(role)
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
        if self.owns_reward:
            state["reward"] = self.reward.state_dict()
        return state

    def _load_state(self, state: dict) -> None:
        if self.owns_reward:
            self.reward.load_state_dict(state["reward"])
        self.learner.load_state_dict({k: v for k, v in state.items() if k != "reward"})

    def _publish(self) -> None:
        version = self.learner.updates
        if self.owns_reward:  # before the model: a policy learner that sees this model finds the reward published
            self.store.publish.remote("reward", version, to_cpu(self.reward.weights()))
        self.store.publish.remote(self.learner.publishes, version, to_cpu(self.learner.weights()))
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

    def _take_reward(self) -> bool:
        """Load the owner's newest published target reward weights, waiting for its first
        publication; False if stopped meanwhile."""
        state = self.reward_weights.newer()
        start = time.perf_counter()
        while state is None and self.reward_weights.version < 0:
            if self._stop.is_set():
                return False
            time.sleep(MODEL_WAIT_S)
            state = self.reward_weights.newer(force=True)
        if state is not None:
            self.reward.load_weights(state)
        self.clock.blocked += time.perf_counter() - start
        return True

    def _learn(self, batch: Batch) -> dict:
        """One update on `batch`. With a learned reward, the batch's rewards are recomputed from
        the stored (C, C₁, I) first, as the local runtime does: the owner's with its current
        target, then its own step; a reader's with the owner's newest published target."""
        if self.owns_reward:
            return self.reward.train_with(self.learner.update, batch.to(self.device))
        if self.reward is not None:
            return self.learner.update(self.reward.relabel(batch.to(self.device)))
        return self.learner.update(batch)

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
        pending = self.replay.request(self.role, batch_size, rt.sample_batches, self.learner.updates)
        pending_imagined = self._sample_imagined()
        while not self._stop.is_set():
            start = time.perf_counter()
            if not self.replay.ready(pending, timeout=1.0):
                self.clock.blocked += time.perf_counter() - start
                continue
            batches = self.replay.result(pending)
            self.clock.blocked += time.perf_counter() - start
            imagined = self._imagined(pending_imagined)
            if imagined is None:
                return self.learner.updates
            # prefetch the next
            pending = self.replay.request(self.role, batch_size, rt.sample_batches, self.learner.updates)
            pending_imagined = self._sample_imagined()
            for batch, imagined_batch in zip(batches.unstack(), imagined):
                if self.model_weights is not None and not self._fresh_model():
                    return self.learner.updates
                if self.reward_weights is not None and not self._take_reward():
                    return self.learner.updates
                start, cpu_start = time.perf_counter(), time.thread_time()
                if imagined_batch is not None:
                    batch = mixed_batch(batch.to(self.device), imagined_batch, self.real_rows)
                with self._lock:
                    metrics = self._learn(batch)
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
        """The learned reward's state dict as of now (what the driver evaluates with), or None
        where this learner does not train it."""
        with self._lock:
            return to_cpu(self.reward.state_dict()) if self.owns_reward else None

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
            if self.reward_weights is not None:  # the owner's publication its batches' rewards come from
                lag["reward_version"] = self.reward_weights.version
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
        self.replay, self.store = ReplayClient(replay, config.runtime.seed + 11), peer(store)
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
            self.inserted, contents = self.replay.contents(self.learner.next_fit_at(self.min_size))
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
