"""The single-process runtime: Algorithm 1 of the paper, deterministic per seed on CPU.

Loop: T = `train_every` vector-env steps (N envs each, so T·N env steps, one Chunk from the task
kind's collector), then C = updates_per_step · T·N update steps, each one model update and one
policy update (critic, and actor on its schedule) on a uniformly sampled replay batch. The
Schedule says when to evaluate, log a metrics row and checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from afterstate_rl.envs import NonFiniteTransitionError, task_kind
from afterstate_rl.learners import Agent, MBPOAgent, build, configure_torch
from afterstate_rl.replay.buffer import load_replay, make_replay
from afterstate_rl.run.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    load_agent_state,
    save_checkpoint,
)
from afterstate_rl.run.config import ConfigError, RunConfig
from afterstate_rl.run.folder import (
    EVAL_SEED_OFFSET,
    check_resumable,
    checkpoint_meta,
    open_run_folder,
    resume_seed,
    write_evaluation,
)
from afterstate_rl.run.interrupts import NonFiniteEnvError
from afterstate_rl.run.loop import run_loop
from afterstate_rl.run.memory import check_memory
from afterstate_rl.run.schedule import Schedule
from afterstate_rl.run.storage import RunStore, run_location


def resolve_device(device: str) -> str:
    """The torch device a runtime config names ("auto": CUDA when a GPU is visible), or ConfigError."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda"):
        index = int(device[5:]) if ":" in device else 0
        if not torch.cuda.is_available() or index >= torch.cuda.device_count():
            raise ConfigError(f"device={device!r} but this machine has {torch.cuda.device_count()} visible CUDA GPU(s); use device=cpu or auto")
    return device


@dataclass
class _Window:
    """What happened since the last metrics row."""

    time: float
    env_step: int
    updates: int
    losses: dict[str, torch.Tensor]
    loss_count: int
    episode_returns: list[float]
    latest: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)  # the agent's after-collect metrics, newest wins


class LocalRuntime:
    """Trains one agent in this process. `resume=True` continues the run folder's latest checkpoint.
    `run_dir`: a path or a store URI (afterstate_rl.run.storage), or the local copy of `run_store`."""

    def __init__(self, config: RunConfig, run_dir: str | Path, resume: bool = False, run_store: RunStore | None = None) -> None:
        if run_store is None:
            run_dir, run_store = run_location(run_dir, resume)
        self.config, self.run_dir, self.run_store = config, Path(run_dir), run_store
        rt, task = config.runtime, config.task
        configure_torch(rt.torch_threads)
        torch.manual_seed(rt.seed)
        self.rng = np.random.default_rng(rt.seed)  # replay sampling
        self.device = resolve_device(rt.device)
        self.kind = task_kind(task, rt.seed, self.device)
        check_memory(self.kind, rt.buffer_size, task.num_envs)  # before any env, replay or run folder
        self.env = self.kind.make_vector(task.num_envs, rt.seed)
        self.eval_env = self.kind.make_eval_env(rt.eval_episodes, rt.seed + EVAL_SEED_OFFSET)
        self.agent: Agent | MBPOAgent = build(config.algo, self.kind.obs_shape, self.kind.act_dim, self.kind.spec, self.device)
        self.learned_reward = self.kind.learned_reward()  # a reward the task trains alongside the agent, or None
        self.storage = self.kind.storage(task.num_envs)
        self.replay = make_replay(self.storage, rt.buffer_size)
        self.env_step = 0
        self.updates = 0
        self.update_credit = 0.0
        self.schedule = Schedule.of(rt)
        self.last_eval: float | None = None
        self.wall_before = 0.0  # seconds this run trained before the checkpoint it resumed from
        collector_state = None
        if resume:
            collector_state = self._restore()  # reads and validates everything before the run folder is touched
            check_resumable(self.run_dir, config, self.env_step)
        # Resumed: new episodes from a seed of the run seed and the step, unless the checkpoint holds
        # the envs' own states (kinds that can read them), which makes the resume exact.
        self.collector = self.kind.collector(self.env, resume_seed(rt.seed, self.env_step))
        self.exact_resume = False
        if collector_state is not None:
            self.exact_resume = self.collector.load_state(collector_state)
        self.lock, self.metrics = open_run_folder(self.run_dir, config, self.env_step if resume else None)
        self.started = time.perf_counter()

    # ----- checkpoints ---------------------------------------------------------------------
    @property
    def meta(self) -> dict[str, Any]:
        return checkpoint_meta(self.config, self.kind)

    def save(self, states: None = None) -> Path:
        runtime_state = {
            "env_step": self.env_step, "updates": self.updates, "update_credit": self.update_credit,
            **self.schedule.state_dict(), "last_eval": self.last_eval,
            "numpy_rng": json.dumps(self.rng.bit_generator.state), "torch_rng": torch.get_rng_state(),
            "collector": self.collector.state(), "wall_time": self.wall_time(),
        }
        if self.learned_reward is not None:
            runtime_state["wgan"] = self.learned_reward.state_dict()
        return save_checkpoint(self.run_dir, self.env_step, self.meta, self.agent.state_dict(), runtime_state,
                               self.replay.save, self.config.runtime.keep_checkpoints)

    def _restore(self) -> dict | None:
        """Load the latest checkpoint; returns the collector's state if it has one."""
        ckpt = latest_checkpoint(self.run_dir, self.meta, lambda path: load_replay(path, self.storage))
        if ckpt.replay.capacity != self.replay.capacity:
            raise CheckpointError(f"checkpoint {ckpt.path} replay has capacity {ckpt.replay.capacity}, this run {self.replay.capacity}")
        load_agent_state(self.agent, ckpt)
        s = ckpt.runtime
        self.replay = ckpt.replay
        self.env_step, self.updates, self.update_credit = int(s["env_step"]), int(s["updates"]), float(s["update_credit"])
        self.schedule.load_state_dict(s)
        self.last_eval = s["last_eval"]
        self.wall_before = float(s.get("wall_time", 0.0))
        self.rng.bit_generator.state = json.loads(s["numpy_rng"])
        torch.set_rng_state(s["torch_rng"])
        if self.learned_reward is not None:
            self.learned_reward.load_state_dict(s["wgan"])
        if "collector" in s:
            return s["collector"]
        return {"rng": json.loads(s["collector_rng"])} if "collector_rng" in s else None  # older checkpoints: the RNG only

    def wall_time(self) -> float:
        """Seconds since the run started, summed over its resumed parts."""
        return self.wall_before + time.perf_counter() - self.started

    # ----- the loop ------------------------------------------------------------------------
    def collect(self, steps: int) -> None:
        """`steps` vector steps into replay (uniform random actions during warm-up)."""
        act = None if self.env_step < self.config.runtime.warmup_steps else self.agent.policy.act
        try:
            chunk = self.collector.collect(act, steps)
        except NonFiniteTransitionError as exc:
            path = self.save()
            raise NonFiniteEnvError(f"{exc} (run env step {self.env_step}); the run stopped and checkpoint {path} "
                                    f"holds everything before that step") from None
        self.replay.add(chunk)
        self.env_step += len(chunk)

    def _update(self, window: _Window) -> None:
        batch = self.replay.sample(self.config.algo.batch_size, self.rng).to(self.device)
        if self.learned_reward is not None:  # the reward as the current learned reward gives it, which then steps too
            metrics = self.learned_reward.train_with(self.agent.update, batch)
        else:
            metrics = self.agent.update(batch)
        for k, v in metrics.items():
            window.losses[k] = window.losses.get(k, 0.0) + v
        window.loss_count += 1
        self.updates += 1

    def _evaluate(self) -> float:
        seed = self.config.runtime.seed + EVAL_SEED_OFFSET
        evaluation = self.kind.evaluate(self.agent.policy.act_deterministic, self.eval_env, seed)
        record = write_evaluation(self.run_dir, f"step_{self.env_step:012d}", self.kind, evaluation, env_step=self.env_step)
        self.last_eval = record["mean"]
        return self.last_eval

    def _log(self, window: _Window, evaluated: bool) -> _Window:
        now = time.perf_counter()
        elapsed = max(now - window.time, 1e-9)
        row: dict[str, Any] = {
            "env_step": self.env_step, "updates": self.updates, "wall_time": self.wall_time(),
            "env_steps_per_s": (self.env_step - window.env_step) / elapsed,
            "updates_per_s": (self.updates - window.updates) / elapsed,
            "train_return": float(np.mean(window.episode_returns)) if window.episode_returns else None,
            "eval_return": self.last_eval if evaluated else None,
        }
        row.update({k: float(v) / window.loss_count for k, v in window.losses.items()})
        row.update({k: float(v) for k, v in window.latest.items()})
        self.metrics.append(row)
        self.metrics.flush()
        return _Window(now, self.env_step, self.updates, {}, 0, [])

    def run(self) -> dict[str, Any]:
        """Train to `total_steps` (afterstate_rl.run.loop); returns the last metrics row."""
        return run_loop(self)

    # ----- the phases the run loop drives ------------------------------------------------------
    def start(self) -> None:
        self.window = _Window(time.perf_counter(), self.env_step, self.updates, {}, 0, [])

    def advance(self) -> bool:
        """One phase of Algorithm 1: `train_every` vector steps, then the updates they owe."""
        rt, algo = self.config.runtime, self.config.algo
        phase_start = self.env_step
        self.collect(rt.train_every)
        self.window.episode_returns.extend(self.collector.pop_returns())
        # Updates are owed for env steps taken after warm-up: C = ratio · (T·N) per phase.
        self.update_credit += rt.updates_per_step * max(0, self.env_step - max(phase_start, rt.warmup_steps))
        if self.env_step > rt.warmup_steps:  # MBPO fits its model and rolls out here; the replay is only read
            self.window.latest.update(self.agent.after_collect(self.replay, self.env_step))
        if len(self.replay) >= algo.batch_size:
            for _ in range(int(self.update_credit)):
                self._update(self.window)
            self.update_credit -= int(self.update_credit)
        return True

    def checkpoint_states(self) -> None:
        return None  # one process: the evaluation and the checkpoint of a step see the same agent

    def evaluate(self, states: None = None) -> float:
        return self._evaluate()

    def log(self, evaluated: bool) -> dict[str, Any]:
        self.window = self._log(self.window, evaluated)
        return self.metrics.rows[-1]

    def stop(self, failed: bool) -> None:
        pass
