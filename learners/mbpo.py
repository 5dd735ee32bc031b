"""MBPO (Janner et al. 2019) and MBPO + AS on the project's SAC: the agent, its rollout-length
schedule and its model buffer.

Every `model_train_every` env steps (250) the model learner fits its Gaussian ensemble
(`mbpo_model`) on every real transition, then makes branched rollouts: `rollout_batch_size`
start states drawn uniformly from the real replay, each rolled `k` steps with the current policy
π(·|s) through the ensemble (one elite per row, TS1), where k follows the task's rollout-length
schedule. Imagined next states are judged by the task's known termination function; a row that
terminates is stored (with d₁ = 1) and not rolled further. Imagined transitions go to the model
buffer only, a ring sized to hold `model_retain_epochs` epochs of rollouts; the real replay is
only ever read. Each policy update (the runtime's `updates_per_step` per env step, 20 in the
original) trains SAC on a batch of which `real_ratio` (5%) is real and the rest imagined.

MBPO + AS (`mbpo-as`) is the same with AS-SAC's afterstate critic, imagining its Eq. 2 target and
Eq. 3 actor objective with the ensemble's elite mean (`GaussianEnsemble.step`).

The pieces, as for every agent: `MBPOModelLearner` (the ensemble, its fits, the schedule and the
model buffer) and a `PolicyLearner` (SAC or AS-SAC). `MBPOAgent` composes them in one process,
sharing the ensemble and the actor: the local runtime calls `after_collect(replay, env_step)`
after each collect past the warm-up (the only place the agent sees the real replay and the env
step) and `update(batch)` per update with a real replay batch. The Ray runtime runs each in its
own actor (distributed.learner_actors): the model learner fits and rolls out while the policy
learner trains, which samples its imagined rows from the model learner's buffer.
"""

from __future__ import annotations

import threading
from typing import Any, Protocol

import numpy as np
import torch

from afterstate_rl.envs import TaskSpec
from afterstate_rl.learners.agent_state import MBPO_MODEL_PARTS, merge_states, split_state
from afterstate_rl.learners.batch import FIELDS, Batch, mixed_batch
from afterstate_rl.learners.algorithms.spec import AlgoConfig  # the config's type; its module imports the algorithms, which import this
from afterstate_rl.learners.mbpo_model import EnsembleLearner, GaussianEnsemble
from afterstate_rl.learners.networks import GaussianActor
from afterstate_rl.learners.policy_learner import Metrics, Policy, PolicyLearner

# (min_epoch, max_epoch, min_length, max_length) per task: the original MBPO configs
# (mbpo/examples/config/*.py; the port's defaults for tasks it has no config for).
ROLLOUT_SCHEDULES: dict[str, tuple[int, int, int, int]] = {
    "Hopper-v5": (20, 100, 1, 15),
    "Walker2d-v5": (20, 150, 1, 1),
    "HalfCheetah-v5": (20, 150, 1, 1),
    "Ant-v5": (20, 100, 1, 25),
    "Humanoid-v5": (20, 300, 1, 25),
}
DEFAULT_ROLLOUT_SCHEDULE = (20, 100, 1, 1)  # tasks the original did not run: one-step rollouts


def rollout_schedule(config: AlgoConfig, task_id: str) -> tuple[int, int, int, int]:
    """The configured schedule, else the task's from the original MBPO, else 1-step rollouts."""
    if config.rollout_schedule is not None:
        return tuple(int(v) for v in config.rollout_schedule)  # type: ignore[return-value]
    return ROLLOUT_SCHEDULES.get(task_id, DEFAULT_ROLLOUT_SCHEDULE)


def rollout_length(epoch: int, schedule: tuple[int, ...]) -> int:
    """k at MBPO epoch `epoch`: min_length until min_epoch, rising linearly to max_length at
    max_epoch, then held (the original's `set_rollout_length`, int() of the interpolation)."""
    min_epoch, max_epoch, min_length, max_length = schedule
    fraction = 1.0 if max_epoch == min_epoch else (epoch - min_epoch) / (max_epoch - min_epoch)
    fraction = min(max(fraction, 0.0), 1.0)
    return int(fraction * (max_length - min_length) + min_length)


def model_buffer_capacity(config: AlgoConfig, length: int) -> int:
    """Rows of `model_retain_epochs` epochs of k-step rollouts: retain · k · rollout_batch_size ·
    epoch_length / model_train_every (the original's `resize_model_pool`)."""
    rollouts_per_epoch = config.rollout_batch_size * config.epoch_length / config.model_train_every
    return max(1, int(config.model_retain_epochs * length * rollouts_per_epoch))


class ModelBuffer:
    """A ring of imagined transitions as tensors on the agent's device: obs, next_obs (C, obs_dim),
    action (C, act_dim), reward, terminated (C,). The oldest rows go first; `resize` keeps the newest."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, device: torch.device) -> None:
        self.obs_dim, self.act_dim, self.device = obs_dim, act_dim, device
        self.capacity, self.size, self._next = 0, 0, 0
        self.data: dict[str, torch.Tensor] = {}
        self.resize(capacity)

    def _empty(self, capacity: int) -> dict[str, torch.Tensor]:
        shapes = {"obs": (self.obs_dim,), "action": (self.act_dim,), "reward": (), "next_obs": (self.obs_dim,), "terminated": ()}
        return {f: torch.zeros((capacity, *shapes[f]), device=self.device) for f in FIELDS}

    def __len__(self) -> int:
        return self.size

    def rows(self) -> dict[str, torch.Tensor]:
        """The stored rows oldest first, (size, ...) per field."""
        order = (torch.arange(self.size, device=self.device) + (self._next - self.size)) % max(self.capacity, 1)
        return {f: t[order] for f, t in self.data.items()}

    def resize(self, capacity: int) -> None:
        """A new capacity, keeping the newest min(size, capacity) rows."""
        if capacity == self.capacity:
            return
        kept = {f: t[-capacity:] for f, t in self.rows().items()} if self.size else {}
        self.data, self.capacity = self._empty(capacity), capacity
        self.size = self._next = 0
        if kept:
            self.add(**kept)

    def add(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor) -> None:
        """Insert n rows (n ≤ capacity kept: the newest)."""
        values = {"obs": obs, "action": action, "reward": reward, "next_obs": next_obs, "terminated": terminated.float()}
        n = obs.shape[0]
        if n > self.capacity:
            values, n = {f: v[-self.capacity:] for f, v in values.items()}, self.capacity
        idx = (torch.arange(n, device=self.device) + self._next) % self.capacity
        for f, v in values.items():
            self.data[f][idx] = v.to(self.device, torch.float32)
        self._next = (self._next + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """`batch_size` rows uniformly with replacement (torch's RNG), as a Batch of tensors."""
        idx = torch.randint(self.size, (batch_size,), device=self.device)
        return Batch(*(self.data[f][idx] for f in FIELDS))

    def state_dict(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "rows": {f: t.cpu() for f, t in self.rows().items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.data, self.capacity, self.size, self._next = self._empty(int(state["capacity"])), int(state["capacity"]), 0, 0
        rows = state["rows"]
        if len(rows["reward"]):
            self.add(**{f: rows[f].to(self.device) for f in FIELDS})


class RealReplay(Protocol):
    """What MBPO reads of the real replay (afterstate_rl.replay.buffer.ReplayBuffer): never writes."""

    def __len__(self) -> int: ...

    def contents(self) -> dict[str, np.ndarray]: ...


class MBPOModelLearner:
    """MBPO's model side: the Gaussian ensemble and its fits, the rollout-length schedule, and the
    model buffer its branched rollouts fill. It rolls out with `actor` (the policy learner's own
    in one process; an acting copy that loads the published weights under Ray). Its state's
    "ensemble" part is what mbpo-as's policy learner imagines with (published as "model" under Ray)."""

    def __init__(self, config: AlgoConfig, obs_dim: int, act_dim: int, task: TaskSpec, actor: GaussianActor,
                 device: str | torch.device = "cpu", ensemble: GaussianEnsemble | None = None) -> None:
        self.config, self.task, self.device, self.actor = config, task, torch.device(device), actor
        self.ensemble = ensemble if ensemble is not None else make_ensemble(config, obs_dim, act_dim).to(self.device)
        self.fitter = EnsembleLearner(self.ensemble, config.model_lr, max_epochs=config.model_max_epochs)
        self.schedule = rollout_schedule(config, task.task_id)
        self.length = rollout_length(0, self.schedule)
        self.model_buffer = ModelBuffer(model_buffer_capacity(config, self.length), obs_dim, act_dim, self.device)
        self.trained_at = -1  # env step of the last model fit; -1: never
        self.started_at = -1  # env step of the first fit: MBPO's epochs count from there (the original's exclude its warm-up)
        # The Ray actor samples the model buffer in one thread while it fits in another.
        self.buffer_lock = threading.Lock()

    @property
    def updates(self) -> int:
        """Gradient steps of the ensemble, over all fits (the run's `model_updates`)."""
        return self.fitter.updates

    @property
    def fits(self) -> int:
        return self.fitter.fits

    def next_fit_at(self, min_size: int) -> int:
        """Transitions the replay must hold before the next fit: `min_size` before the first, then
        `model_train_every` more than at the last (as `due` counts)."""
        return min_size if self.trained_at < 0 else self.trained_at + self.config.model_train_every

    def weights(self) -> dict:
        """The ensemble's weights, scaler and elites: what mbpo-as's policy learner imagines with."""
        return self.ensemble.state_dict()

    def due(self, env_step: int) -> bool:
        """Whether a fit is due at this env step: the first call, then every `model_train_every`."""
        return self.trained_at < 0 or env_step - self.trained_at >= self.config.model_train_every

    def epoch(self, env_step: int) -> int:
        """MBPO's epoch at this env step: epochs of epoch_length since the first model fit."""
        return max(0, env_step - self.started_at) // self.config.epoch_length if self.started_at >= 0 else 0

    def fit(self, replay: dict[str, np.ndarray | torch.Tensor], env_step: int) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
        """Fit the ensemble on every transition of `replay` (the real replay's contents, fields of
        (N, ...)) and set k for this epoch. Returns the data as tensors on this learner's device
        (the rollouts start from its states) and the fit's metrics.

        The epoch of the schedule is (env_step − the first fit's env step) // epoch_length: as in
        the original, epochs count from the end of the random warm-up."""
        if self.started_at < 0:
            self.started_at = env_step
        # np.require: Ray hands over read-only arrays, which torch will not wrap without a copy.
        data = {f: torch.as_tensor(np.require(v, requirements="CW") if isinstance(v, np.ndarray) else v, device=self.device)
                for f, v in replay.items() if f in FIELDS}
        metrics = self.fitter.fit(data["obs"], data["action"], data["reward"], data["next_obs"])
        self.trained_at = env_step
        self.length = rollout_length(self.epoch(env_step), self.schedule)
        return data, metrics

    @torch.no_grad()
    def rollout(self, obs: torch.Tensor, length: int) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
        """Branched rollouts of `length` steps from start states obs (R, obs_dim): a ~ π(·|s) (the
        current policy, sampling as in training), (s₁, r) from one elite per row (TS1), d₁ by the
        task's termination function; terminated rows stop. Returns the imagined rows (field ->
        (n, ...), step by step) and rollout_transitions (rows) and rollout_terminated."""
        steps: list[tuple[torch.Tensor, ...]] = []
        for _ in range(length):
            if obs.shape[0] == 0:
                break
            action = self.actor.sample_action(obs)
            next_obs, reward = self.ensemble.sample(obs, action)
            terminated = self.task.termination_fn(next_obs)
            steps.append((obs, action, reward, next_obs, terminated.float()))
            obs = next_obs[~terminated]
        rows = {f: torch.cat([step[i] for step in steps]) for i, f in enumerate(FIELDS)} if steps else {}
        stored = len(rows["reward"]) if rows else 0
        terminated_rows = int(rows["terminated"].sum()) if rows else 0
        return rows, {"rollout_transitions": float(stored), "rollout_terminated": float(terminated_rows)}

    def store(self, rows: dict[str, torch.Tensor]) -> None:
        """Size the model buffer for the current k (keeping its newest rows), then add `rows`."""
        with self.buffer_lock:
            self.model_buffer.resize(model_buffer_capacity(self.config, self.length))
            if rows:
                self.model_buffer.add(**rows)

    def fit_and_rollout(self, replay: dict[str, np.ndarray], env_step: int) -> dict[str, float]:
        """One MBPO model step: fit on all of `replay` (the real replay's contents, only read),
        roll out from `rollout_batch_size` of its states, store the rollouts. Returns the metrics."""
        data, metrics = self.fit(replay, env_step)
        start = data["obs"][torch.randint(len(data["obs"]), (self.config.rollout_batch_size,), device=self.device)]
        rows, rolled = self.rollout(start, self.length)
        self.store(rows)
        return {**metrics, **rolled, "rollout_length": float(self.length), "model_buffer_size": float(len(self.model_buffer))}

    def sample(self, rows: int) -> Batch | None:
        """`rows` imagined transitions drawn uniformly (None while the buffer is empty)."""
        with self.buffer_lock:
            return self.model_buffer.sample(rows) if len(self.model_buffer) else None

    def state_dict(self) -> dict:
        """Ensemble (weights, scaler, elites, optimiser), model buffer and counters: tensors and
        plain containers only. The model buffer is saved whole, so a resumed run draws from the
        same imagined data (at the original's Hopper settings, up to 6M rows, ~0.7 GB)."""
        with self.buffer_lock:
            buffer = self.model_buffer.state_dict()
        return {**self.fitter.state_dict(), "model_buffer": buffer,
                "mbpo": {"trained_at": self.trained_at, "started_at": self.started_at, "rollout_length": self.length},
                "counters": {"model_updates": self.updates}}

    def load_state_dict(self, state: dict) -> None:
        self.fitter.load_state_dict(state)
        self.model_buffer.load_state_dict(state["model_buffer"])
        mbpo = state["mbpo"]
        self.trained_at, self.started_at, self.length = int(mbpo["trained_at"]), int(mbpo["started_at"]), int(mbpo["rollout_length"])


def make_ensemble(config: AlgoConfig, obs_dim: int, act_dim: int) -> GaussianEnsemble:
    """The Gaussian ensemble `config` describes."""
    return GaussianEnsemble(obs_dim, act_dim, config.ensemble_size, config.elites, config.ensemble_hidden)


class MBPOAgent:
    """MBPO (algo 'mbpo') or MBPO + AS ('mbpo-as') in one process: SAC (or AS-SAC) on real and
    imagined data, with the same interface as `Agent` (policy, update, state_dict, after_collect)."""

    def __init__(self, config: AlgoConfig, obs_dim: int, act_dim: int, task: TaskSpec, device: str | torch.device = "cpu") -> None:
        if not config.mbpo:
            raise ValueError(f"MBPOAgent runs algo mbpo or mbpo-as, not {config.algo!r}")
        self.config, self.device = config, torch.device(device)
        ensemble = make_ensemble(config, obs_dim, act_dim).to(self.device)
        self.policy_learner = PolicyLearner(config, (obs_dim,), act_dim, task, ensemble if config.afterstate else None, self.device)
        self.policy: Policy = self.policy_learner.policy
        self.model_learner = MBPOModelLearner(config, obs_dim, act_dim, task, self.policy.actor, self.device, ensemble)
        self.real_rows = config.real_rows

    def after_collect(self, replay: RealReplay, env_step: int) -> Metrics:
        """Every `model_train_every` env steps (and the first time it is called): fit the ensemble
        on all of `replay`, set k for this epoch, resize the model buffer, roll out. The replay is
        only read. Returns the fit's and the rollout's metrics ({} when nothing was due).

        Unlike the port, which first fits 250 steps after the warm-up (training SAC on real data
        only until then), the first fit is at the first call, so no policy update runs without
        imagined data."""
        if not self.model_learner.due(env_step):
            return {}
        return {k: torch.tensor(v) for k, v in self.model_learner.fit_and_rollout(replay.contents(), env_step).items()}

    def update(self, batch: Batch) -> Metrics:
        """One SAC (AS-SAC) update on the mix of `batch` (a real replay batch) and model data."""
        real = batch.to(self.device)
        imagined = self.model_learner.sample(len(real) - min(self.real_rows, len(real)))
        return self.policy_learner.update(mixed_batch(real, imagined, self.real_rows))

    @property
    def policy_updates(self) -> int:
        return self.policy_learner.updates

    @property
    def model_updates(self) -> int:
        return self.model_learner.updates

    def state_dict(self) -> dict:
        """Both learners' states as one flat dict (agent_state.merge_states, the checkpoint layout)."""
        return merge_states(self.policy_learner.state_dict(), self.model_learner.state_dict())

    def load_state_dict(self, state: dict) -> None:
        # The parts' names without building a state (which would copy the whole model buffer).
        expected = {k for k in self.policy_learner.state_dict() if k != "counters"} | {*MBPO_MODEL_PARTS, "counters"}
        if set(state) != expected:
            raise ValueError(f"agent state has parts {sorted(state)}, this agent expects {sorted(expected)}")
        policy_part, model_part = split_state(state)
        self.policy_learner.load_state_dict(policy_part)
        self.model_learner.load_state_dict(model_part)


__all__ = ["DEFAULT_ROLLOUT_SCHEDULE", "MBPOAgent", "MBPOModelLearner", "ModelBuffer", "ROLLOUT_SCHEDULES", "make_ensemble",
           "mixed_batch", "model_buffer_capacity", "rollout_length", "rollout_schedule"]
