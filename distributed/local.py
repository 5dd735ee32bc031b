"""The single-process runtime: Algorithm 1 of the paper, deterministic per seed on CPU.

Loop: T = `train_every` vector-env steps (N envs each, so T·N env steps), then
C = updates_per_step · T·N update steps, each one model update and one policy update
(critic, and actor on its schedule) on a uniformly sampled replay batch. Periodically:
deterministic evaluation, a metrics row, a checkpoint.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml
from tqdm import tqdm

from afterstate_rl.distributed.checkpoint import CheckpointError, latest_checkpoint, load_agent_state, save_checkpoint
from afterstate_rl.distributed.config import KEY_SECTION, SECTIONS, ConfigError, RunConfig, flatten_yaml
from afterstate_rl.distributed.metrics import MetricsLog
from afterstate_rl.distributed.replay import ReplayBuffer, transition_fields
from afterstate_rl.envs import make_eval_vector, make_vector, real_next_obs
from afterstate_rl.learners import Agent, Policy, build

EVAL_SEED_OFFSET = 1_000_000  # eval episodes never share seeds with training envs


class NonFiniteEnvError(RuntimeError):
    pass


def resolve_device(device: str) -> str:
    """The torch device a runtime config names ("auto": CUDA when a GPU is visible), or ConfigError."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda"):
        index = int(device[5:]) if ":" in device else 0
        if not torch.cuda.is_available() or index >= torch.cuda.device_count():
            raise ConfigError(f"device={device!r} but this machine has {torch.cuda.device_count()} visible CUDA GPU(s); use device=cpu or auto")
    return device


def env_dims(env: gym.vector.VectorEnv) -> tuple[int | tuple[int, int, int], int]:
    """(observation size, action size); PaintGym's observations are the learners' (7, S, S) planes."""
    obs_space, act_space = env.single_observation_space, env.single_action_space
    if isinstance(obs_space, gym.spaces.Dict) and "canvas" in obs_space.spaces and isinstance(act_space, gym.spaces.Box):
        size = obs_space["canvas"].shape[0]
        return (7, size, size), int(np.prod(act_space.shape))
    if not isinstance(obs_space, gym.spaces.Box) or not isinstance(act_space, gym.spaces.Box):
        raise ConfigError(f"only Box observation and action spaces are supported, got {obs_space} and {act_space}")
    return int(np.prod(obs_space.shape)), int(np.prod(act_space.shape))


def evaluate(policy: Policy, env: gym.vector.VectorEnv, seed: int) -> np.ndarray:
    """One deterministic episode per sub-env of `env`; returns their undiscounted returns (N,)."""
    obs, _ = env.reset(seed=seed)
    returns = np.zeros(env.num_envs)
    done = np.zeros(env.num_envs, dtype=bool)
    while not done.all():
        obs, reward, terminated, truncated, _ = env.step(policy.act(obs.astype(np.float32), deterministic=True))
        returns += np.where(done, 0.0, reward)
        done |= terminated | truncated
    return returns


def read_run_config(run_dir: Path) -> RunConfig:
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"{run_dir} is not a run folder: it has no config.yaml")
    return RunConfig.from_flat(flatten_yaml(yaml.safe_load(path.read_text()), str(path)))


def write_run_config(run_dir: Path, config: RunConfig) -> None:
    flat = config.to_flat()
    doc = {s: {k: v for k, v in flat.items() if KEY_SECTION[k] == s} for s in SECTIONS}
    (run_dir / "config.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))


def open_run_folder(run_dir: Path, config: RunConfig, resume_step: int | None) -> MetricsLog:
    """Prepare the run folder: a fresh run writes config.yaml; a resumed one (resume_step, the
    checkpoint's env step, already validated) keeps it and its metrics up to that step."""
    if resume_step is None:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_run_config(run_dir, config)
    (run_dir / "eval").mkdir(exist_ok=True)
    return MetricsLog(run_dir / "metrics.parquet", resume_step=resume_step)


@dataclass
class _Window:
    """What happened since the last metrics row."""

    time: float
    env_step: int
    updates: int
    losses: dict[str, torch.Tensor]
    loss_count: int
    episode_returns: list[float]


class LocalRuntime:
    """Trains one agent in this process. `resume=True` continues the run folder's latest checkpoint."""

    def __init__(self, config: RunConfig, run_dir: str | Path, resume: bool = False) -> None:
        self.config, self.run_dir = config, Path(run_dir)
        rt, task = config.runtime, config.task
        torch.set_num_threads(rt.torch_threads)
        torch.manual_seed(rt.seed)
        self.rng = np.random.default_rng(rt.seed)
        self.device = resolve_device(rt.device)
        self.env, self.eval_env = self._make_envs()
        self.obs_dim, self.act_dim = env_dims(self.env)
        self.agent: Agent = build(config.algo, self.obs_dim, self.act_dim, task.spec(), self.device)
        self.replay = self._make_replay()
        self.env_step = 0
        self.updates = 0
        self.update_credit = 0.0
        self.next_eval = rt.eval_interval
        self.next_log = rt.log_interval
        self.next_checkpoint = rt.checkpoint_interval
        self.last_eval: float | None = None
        if resume:
            self._restore()  # reads and validates everything before the run folder is touched
        self.metrics = open_run_folder(self.run_dir, config, self.env_step if resume else None)

    # ----- what differs per kind of task (PaintRuntime overrides these) ---------------------
    def _make_envs(self) -> tuple[gym.vector.VectorEnv, gym.vector.VectorEnv]:
        task, rt = self.config.task, self.config.runtime
        return (make_vector(task.env, task.num_envs, rt.seed, task.max_episode_steps),
                make_eval_vector(task, rt.eval_episodes, rt.seed + EVAL_SEED_OFFSET))

    def _make_replay(self) -> ReplayBuffer:
        return ReplayBuffer(self.config.runtime.buffer_size, transition_fields(self.obs_dim, self.act_dim))

    def _load_replay(self, path: Path) -> ReplayBuffer:
        return ReplayBuffer.load(path)

    def _extra_state(self) -> dict[str, Any]:
        """Further state a checkpoint keeps (tensors and plain containers)."""
        return {}

    def _restore_extra(self, state: dict[str, Any]) -> None:
        pass

    def _batch(self) -> dict[str, torch.Tensor]:
        """One uniformly sampled replay batch as the Agent's tensors."""
        return {k: torch.from_numpy(v).to(self.device, non_blocking=True)
                for k, v in self.replay.sample(self.config.algo.batch_size, self.rng).items()}

    # ----- checkpoints ---------------------------------------------------------------------
    @property
    def meta(self) -> dict[str, Any]:
        return {"algo": self.config.algo.algo, "env": self.config.task.env, "obs_dim": self.obs_dim, "act_dim": self.act_dim}

    def save(self) -> Path:
        runtime_state = {
            "env_step": self.env_step, "updates": self.updates, "update_credit": self.update_credit,
            "next_eval": self.next_eval, "next_log": self.next_log, "next_checkpoint": self.next_checkpoint,
            "last_eval": self.last_eval, "numpy_rng": json.dumps(self.rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(), **self._extra_state(),
        }
        return save_checkpoint(self.run_dir, self.env_step, self.meta, self.agent.state_dict(), runtime_state,
                               self.replay.save, self.config.runtime.keep_checkpoints)

    def _restore(self) -> None:
        ckpt = latest_checkpoint(self.run_dir, self.meta, self._load_replay)
        if getattr(ckpt.replay, "fields", None) != getattr(self.replay, "fields", None) or ckpt.replay.capacity != self.replay.capacity:
            raise CheckpointError(f"checkpoint {ckpt.path} replay has capacity {ckpt.replay.capacity}, this run {self.replay.capacity}")
        load_agent_state(self.agent, ckpt)
        s = ckpt.runtime
        self.replay = ckpt.replay
        self.env_step, self.updates, self.update_credit = int(s["env_step"]), int(s["updates"]), float(s["update_credit"])
        self.next_eval, self.next_log, self.next_checkpoint = int(s["next_eval"]), int(s["next_log"]), int(s["next_checkpoint"])
        self.last_eval = s["last_eval"]
        self.rng.bit_generator.state = json.loads(s["numpy_rng"])
        torch.set_rng_state(s["torch_rng"])
        self._restore_extra(s)

    # ----- the loop ------------------------------------------------------------------------
    def _reset_obs(self) -> np.ndarray:
        # A fresh run resets with the run seed; a resumed one with a seed of (seed, env step), since
        # simulator states are not checkpointed: it continues at the same step with new episodes.
        seed = self.config.runtime.seed
        if self.env_step:
            seed = int(np.random.SeedSequence([seed, self.env_step]).generate_state(1)[0] % 2**31)
        obs, _ = self.env.reset(seed=seed)
        return obs.astype(np.float32)

    def _check_finite(self, obs: np.ndarray, next_obs: np.ndarray, reward: np.ndarray) -> None:
        bad = ~np.isfinite(obs).all(1) | ~np.isfinite(next_obs).all(1) | ~np.isfinite(reward)
        if bad.any():
            env_index = int(np.flatnonzero(bad)[0])
            path = self.save()
            what = "reward" if not np.isfinite(reward[env_index]) else "observation"
            raise NonFiniteEnvError(
                f"env {env_index} emitted a non-finite {what} at env step {self.env_step}; "
                f"the run stopped and checkpoint {path} holds everything before that step")

    def _update(self, window: _Window) -> None:
        batch = self._batch()
        metrics = self.agent.model_update(batch)
        metrics.update(self.agent.policy_update(batch))
        for k, v in metrics.items():
            window.losses[k] = window.losses.get(k, 0.0) + v
        window.loss_count += 1
        self.updates += 1

    def _evaluate(self) -> float:
        returns = evaluate(self.agent.policy, self.eval_env, self.config.runtime.seed + EVAL_SEED_OFFSET)
        self.last_eval = float(returns.mean())
        record = {"env_step": self.env_step, "mean": self.last_eval, "std": float(returns.std()), "returns": returns.tolist()}
        (self.run_dir / "eval" / f"step_{self.env_step:012d}.json").write_text(json.dumps(record))
        return self.last_eval

    def _log(self, window: _Window, evaluated: bool) -> _Window:
        now = time.perf_counter()
        elapsed = max(now - window.time, 1e-9)
        row: dict[str, Any] = {
            "env_step": self.env_step, "updates": self.updates, "wall_time": now,
            "env_steps_per_s": (self.env_step - window.env_step) / elapsed,
            "updates_per_s": (self.updates - window.updates) / elapsed,
            "train_return": float(np.mean(window.episode_returns)) if window.episode_returns else None,
            "eval_return": self.last_eval if evaluated else None,
        }
        row.update({k: float(v) / window.loss_count for k, v in window.losses.items()})
        self.metrics.append(row)
        self.metrics.flush()
        return _Window(now, self.env_step, self.updates, {}, 0, [])

    def collect_step(self, obs: np.ndarray, episode_return: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """One vector-env step into replay: returns the next observations and the returns of
        episodes that just ended (None if none did). `episode_return` (N,) is updated in place."""
        n = self.env.num_envs
        if self.env_step < self.config.runtime.warmup_steps:
            action = self.rng.uniform(-1.0, 1.0, (n, self.act_dim)).astype(np.float32)
        else:
            action = self.agent.policy.act(obs)
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        next_obs = next_obs.astype(np.float32, copy=False)
        final_obs = real_next_obs(next_obs, terminated, truncated, info).astype(np.float32, copy=False)
        self._check_finite(final_obs, next_obs, reward)
        self.replay.add({"obs": obs, "action": action, "reward": reward.astype(np.float32),
                         "next_obs": final_obs, "terminated": terminated.astype(np.float32)})
        self.env_step += n
        episode_return += reward
        done = terminated | truncated
        finished = None
        if done.any():
            finished = episode_return[done].copy()
            episode_return[done] = 0.0
        return next_obs, finished

    def run(self) -> dict[str, Any]:
        """Train to `total_steps`; returns the last metrics row."""
        rt, algo = self.config.runtime, self.config.algo
        n = self.env.num_envs
        obs = self._reset_obs()
        episode_return = np.zeros(n)
        window = _Window(time.perf_counter(), self.env_step, self.updates, {}, 0, [])
        bar = tqdm(total=rt.total_steps, initial=self.env_step, unit="step", disable=not rt.progress, dynamic_ncols=True)
        last_bar = time.perf_counter()
        try:
            while self.env_step < rt.total_steps:
                phase_start = self.env_step
                for _ in range(rt.train_every):
                    obs, finished_returns = self.collect_step(obs, episode_return)
                    if finished_returns is not None:
                        window.episode_returns.extend(finished_returns.tolist())
                    bar.update(n)
                # Updates are owed for env steps taken after warm-up: C = ratio · (T·N) per phase.
                self.update_credit += rt.updates_per_step * max(0, self.env_step - max(phase_start, rt.warmup_steps))
                if len(self.replay) >= algo.batch_size:
                    for _ in range(int(self.update_credit)):
                        self._update(window)
                    self.update_credit -= int(self.update_credit)

                finished = self.env_step >= rt.total_steps
                evaluated = False
                if self.env_step >= self.next_eval or finished:
                    eval_return = self._evaluate()
                    evaluated = True
                    bar.write(f"step {self.env_step}: eval return {eval_return:.1f} over {rt.eval_episodes} episodes")
                    while self.next_eval <= self.env_step:
                        self.next_eval += rt.eval_interval
                if self.env_step >= self.next_log or evaluated:
                    window = self._log(window, evaluated)
                    while self.next_log <= self.env_step:
                        self.next_log += rt.log_interval
                if self.env_step >= self.next_checkpoint or finished:
                    self.save()
                    while self.next_checkpoint <= self.env_step:
                        self.next_checkpoint += rt.checkpoint_interval
                if time.perf_counter() - last_bar > 0.5 and self.metrics.rows:
                    last = self.metrics.rows[-1]
                    bar.set_postfix({"sps": f"{last['env_steps_per_s']:.0f}", "ups": f"{last['updates_per_s']:.0f}",
                                     "eval": "-" if self.last_eval is None else f"{self.last_eval:.1f}",
                                     **{k: f"{last[k]:.3g}" for k in ("critic_loss", "actor_loss", "dynamics_loss") if last.get(k) is not None}},
                                    refresh=False)
                    last_bar = time.perf_counter()
        finally:
            bar.close()
            self.metrics.flush()
        return self.metrics.rows[-1] if self.metrics.rows else {}


def evaluate_run(run_dir: str | Path, episodes: int, seed: int | None = None, video: Path | None = None) -> dict[str, Any]:
    """Evaluate the latest checkpoint of a run folder: `episodes` deterministic episodes.

    Writes eval/checkpoint_step_<N>.json into the run folder and returns the same record
    (PaintGym: also the PNG grid, and `video`, an MP4 of the first episode).
    """
    run_dir = Path(run_dir)
    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    config = read_run_config(run_dir)
    seed = config.runtime.seed + EVAL_SEED_OFFSET if seed is None else seed
    if config.task.is_paint:
        from afterstate_rl.distributed.paint_runtime import paint_evaluate_run

        return paint_evaluate_run(run_dir, config, episodes, seed, video)
    if video is not None:
        raise ConfigError("--video is available for PaintGym runs only")
    env = make_eval_vector(config.task, episodes, seed)
    obs_dim, act_dim = env_dims(env)
    agent = build(config.algo, obs_dim, act_dim, config.task.env)
    ckpt = latest_checkpoint(run_dir, {"algo": config.algo.algo, "env": config.task.env, "obs_dim": obs_dim, "act_dim": act_dim})
    load_agent_state(agent, ckpt)
    returns = evaluate(agent.policy, env, seed)
    step = int(ckpt.runtime["env_step"])
    record = {"env_step": step, "episodes": episodes, "seed": seed, "mean": float(returns.mean()),
              "std": float(returns.std()), "returns": returns.tolist()}
    (run_dir / "eval").mkdir(exist_ok=True)
    (run_dir / "eval" / f"checkpoint_step_{step:012d}.json").write_text(json.dumps(record))
    return record
