"""A trained agent from a run folder, for use in Python: `load(run_dir).predict(obs)`.

    import afterstate_rl
    agent = afterstate_rl.load("runs/as-sac-Pendulum-v1-s0-...")   # the latest checkpoint
    env = agent.make_env()                                             # the run's task, as Gymnasium gives it
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(agent.predict(obs))

`predict` takes observations as the env returns them and gives actions in the env's own units
(the policy acts in [-1, 1]; Box actions are rescaled to the env's bounds), or the candidate's
index for a candidate-set task (RecSim). `evaluate` is `afterstate eval` without the files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from afterstate_rl.envs import Evaluation, TaskKind, task_kind
from afterstate_rl.learners import build
from afterstate_rl.run.checkpoint import (
    Checkpoint,
    CheckpointError,
    latest_checkpoint,
    list_checkpoints,
    load_agent_state,
    load_checkpoint,
)
from afterstate_rl.run.config import RunConfig
from afterstate_rl.run.folder import EVAL_SEED_OFFSET, checkpoint_meta, read_run_config
from afterstate_rl.run.storage import RunStore, is_store_uri, local_path


def _action_bounds(env: gym.vector.VectorEnv) -> tuple[np.ndarray, np.ndarray] | None:
    """The env's own Box action bounds under the [-1, 1] rescaling (None: not a Box)."""
    base = env.unwrapped
    space = base.envs[0].unwrapped.action_space if hasattr(base, "envs") else base.single_action_space
    if not isinstance(space, gym.spaces.Box):
        return None
    return space.low.astype(np.float64), space.high.astype(np.float64)


@dataclass
class TrainedAgent:
    """An agent as a checkpoint of its run folder holds it.

    config: the run's RunConfig; env_step: the env steps it was trained for; checkpoint: its
    folder; kind: the task kind (observation layout, evaluation).
    """

    config: RunConfig
    env_step: int
    checkpoint: Path
    kind: TaskKind
    _policy: Any
    _bounds: tuple[np.ndarray, np.ndarray] | None

    def predict(self, obs: Any, deterministic: bool = True) -> np.ndarray:
        """Actions for a batch of observations as the env returns them ((N, ...) or one unbatched
        observation): (N, act_dim) in the env's units, or (N,) candidate indices; one action for
        one observation. `deterministic=False` explores as in training."""
        learner_obs = self.kind.learner_obs(obs)
        single = learner_obs.ndim == len(self.kind.obs_shape)
        if single:
            learner_obs = learner_obs[None]
        action = self._policy.act(learner_obs, deterministic=deterministic)
        if self._bounds is not None:
            low, high = self._bounds
            action = (low + (np.asarray(action, np.float64) + 1.0) * 0.5 * (high - low)).astype(np.float32)
        return action[0] if single else action

    def make_env(self, num_envs: int = 1) -> gym.vector.VectorEnv:
        """`num_envs` evaluation envs of the run's task in the env's own action units (what
        `predict` returns), as a Gymnasium vector env."""
        env = self.kind.make_eval_env(num_envs, self.config.runtime.seed + EVAL_SEED_OFFSET)
        if isinstance(env, gym.wrappers.vector.RescaleAction):
            return env.env
        if hasattr(env.unwrapped, "envs"):  # a registered task's sync vector env, rescaled per env: made again without it
            env.close()
            steps = self.config.task.eval_max_episode_steps
            return gym.make_vec(self.config.task.env, num_envs=num_envs, vectorization_mode="sync",
                                vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
                                **({} if steps is None else {"max_episode_steps": steps}), **self.config.task.env_kwargs)
        return env

    def evaluate(self, episodes: int = 10, seed: int | None = None) -> Evaluation:
        """`episodes` deterministic episodes, as `afterstate eval` plays them (same seed by default)."""
        seed = self.config.runtime.seed + EVAL_SEED_OFFSET if seed is None else seed
        env = self.kind.make_eval_env(episodes, seed)
        try:
            return self.kind.evaluate(lambda obs: self._policy.act(obs, deterministic=True), env, seed)
        finally:
            env.close()


def load(run_dir: str | Path, checkpoint: str | Path | None = None) -> TrainedAgent:
    """The agent of a run folder at its latest loadable checkpoint, or at `checkpoint` (a
    checkpoint folder, or its name such as step_000000010000). CheckpointError or ConfigError,
    naming the folder, when there is none or it does not fit the run. `run_dir` may be a store
    URI (s3://..., afterstate_rl.run.storage): the run is pulled into its local copy first."""
    if is_store_uri(run_dir):
        run_dir = RunStore(str(run_dir)).pull()  # read only: nothing is written to the store
    run_dir = local_path(run_dir)
    config = read_run_config(run_dir)
    kind = task_kind(config.task, config.runtime.seed)
    meta = checkpoint_meta(config, kind)
    if checkpoint is None:
        ckpt: Checkpoint = latest_checkpoint(run_dir, meta, None)
    else:
        path = Path(checkpoint)
        path = path if path.is_dir() else run_dir / "checkpoints" / path.name
        if not path.is_dir():
            names = ", ".join(p.name for p in list_checkpoints(run_dir)) or "none"
            raise CheckpointError(f"{run_dir} has no checkpoint {checkpoint!s}; its checkpoints: {names}")
        ckpt = load_checkpoint(path, meta, None)
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    load_agent_state(agent, ckpt)
    reward = kind.learned_reward()
    if reward is not None and "wgan" in ckpt.runtime:
        reward.load_state_dict(ckpt.runtime["wgan"])
    probe = kind.make_eval_env(1, config.runtime.seed)
    bounds = _action_bounds(probe)
    probe.close()
    return TrainedAgent(config, int(ckpt.runtime["env_step"]), ckpt.path, kind, agent.policy, bounds)
