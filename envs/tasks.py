"""Task registry and vector-env construction.

Every env the agents see has actions normalised to [-1, 1] (RescaleAction) and uses Gymnasium's
*same-step* autoreset: when a sub-env terminates or truncates, `step` returns the reset
observation and puts the real last observation in `info["final_obs"]`. So every step of the
vector env is a real transition; `real_next_obs` recovers s₁ for the ones that ended an episode.
(With the default next-step autoreset, the step after an episode end ignores the action and is
not a transition; keeping it out of replay is the classic Gymnasium 1.x bug this avoids.)
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib
import sys
from dataclasses import dataclass
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from afterstate_rl.envs import paint, pendulum_gt, recsim
from afterstate_rl.envs.paint.config import PaintConfig
from afterstate_rl.envs.termination import (
    TerminationFn,
    ant_terminated,
    hopper_terminated,
    humanoid_terminated,
    never_terminates,
    walker2d_terminated,
)

ModelFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class TaskSpec:
    """What the learners may know about a task besides its spaces."""

    task_id: str
    termination_fn: TerminationFn | None  # None: not known (an env outside the registry)
    gt_dynamics: ModelFn | None = None  # (obs, normalised action) -> next obs
    gt_reward: ModelFn | None = None  # (obs, normalised action) -> reward, shape (B,)
    gt_transition_reward: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None  # (obs, next obs) -> reward
    episode_steps: int | None = None  # fixed episode length (PaintGym: its step plane advances by 1/episode_steps)
    kind: str = "vector"  # the envs.kinds TaskKind that makes, collects, stores and evaluates it
    candidates: tuple[int, int] | None = None  # (K, d): observations end with K candidate actions of d features (RecSim)


PAINT_EPISODE_STEPS = 50


def paint_spec(episode_steps: int) -> TaskSpec:
    """PaintGym's spec for episodes of `episode_steps` steps: GT = the renderer and its L2 reward."""
    return TaskSpec(paint.ENV_ID, paint.planes_terminated, functools.partial(paint.planes_dynamics, episode_steps=episode_steps),
                    functools.partial(paint.planes_reward, episode_steps=episode_steps), paint.planes_transition_reward,
                    episode_steps, kind="canvas")


def recsim_spec(params: recsim.RecSimParams) -> TaskSpec:
    """RecSim's spec: K candidates of n features at the end of each observation; no termination
    (episodes are cut by the time limit), no exact models (the user is stochastic)."""
    return TaskSpec(recsim.ENV_ID, never_terminates, episode_steps=recsim.EPISODE_STEPS, kind="candidates",
                    candidates=(params.candidates, params.categories))


TASKS: dict[str, TaskSpec] = {
    spec.task_id: spec
    for spec in [
        TaskSpec("Pendulum-v1", never_terminates, pendulum_gt.pendulum_dynamics, pendulum_gt.pendulum_reward),
        TaskSpec("Ant-v5", ant_terminated),
        TaskSpec("HalfCheetah-v5", never_terminates),
        TaskSpec("Hopper-v5", hopper_terminated),
        TaskSpec("Humanoid-v5", humanoid_terminated),
        TaskSpec("Pusher-v5", never_terminates),
        TaskSpec("Reacher-v5", never_terminates),
        TaskSpec("Swimmer-v5", never_terminates),
        TaskSpec("Walker2d-v5", walker2d_terminated),
        paint_spec(PAINT_EPISODE_STEPS),
        recsim_spec(recsim.RecSimParams()),
    ]
}


class UnknownTaskError(ValueError):
    pass


def task_spec(task_id: str) -> TaskSpec:
    """What the learners may know about a task: the registry's entry, or for any other Gymnasium
    env id (`Id-v0`, or `package.module:Id-v0`, whose module is imported first and registers it)
    the general spec: no known termination function, no exact models."""
    if task_id in TASKS:
        return TASKS[task_id]
    return _general_spec(str(task_id))


@functools.lru_cache(maxsize=None)
def _general_spec(task_id: str) -> TaskSpec:
    module, _, name = task_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise UnknownTaskError(f"env {task_id!r}: module {module!r} cannot be imported ({type(exc).__name__}: {exc}); it must be "
                                   "importable in every process of the run (installed, or on PYTHONPATH)") from None
    if name not in gym.registry:
        close = difflib.get_close_matches(name, [*TASKS, *gym.registry], n=2, cutoff=0.6)
        hint = f" (did you mean {' or '.join(close)}?)" if close else ""
        raise UnknownTaskError(f"unknown task {task_id!r}{hint}: neither one of this project's tasks ({', '.join(TASKS)}) nor a "
                               "registered Gymnasium env id (give `package.module:Id-v0` to import the package that registers it)") from None
    check_general_spaces(task_id)
    close = difflib.get_close_matches(name, list(TASKS), n=1, cutoff=0.8)
    if close:  # HalfCheetah-v4 runs, but without what this project knows of HalfCheetah-v5
        print(f"afterstate: note: env {task_id!r} runs on the general path (no known termination function or presets); "
              f"this project's task {close[0]!r} is close", file=sys.stderr)
    return TaskSpec(task_id, None)


def check_general_spaces(task_id: str) -> None:
    """An env outside the registry runs on the vector path: a flat Box observation and a Box
    action with finite bounds (the policy's [-1, 1] is rescaled to them); UnknownTaskError naming
    the space otherwise."""
    try:
        probe = gym.make(task_id)
    except Exception as exc:  # an env's own constructor may raise anything
        raise UnknownTaskError(f"env {task_id!r} cannot be made: {type(exc).__name__}: {exc}") from None
    obs_space, act_space = probe.observation_space, probe.action_space
    probe.close()
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise UnknownTaskError(f"env {task_id!r} has observation space {obs_space}; the algorithms here take a flat Box "
                               "(state vector) observation for an env outside this project's tasks")
    if not isinstance(act_space, gym.spaces.Box) or len(act_space.shape) != 1:
        raise UnknownTaskError(f"env {task_id!r} has action space {act_space}; continuous control needs a flat Box action")
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        raise UnknownTaskError(f"env {task_id!r} has unbounded actions {act_space}: the policy's tanh actions in [-1, 1] are "
                               "rescaled to the env's bounds, which must be finite (wrap the env with gymnasium.wrappers.ClipAction "
                               "and finite bounds)")


# The task's sub-sections: section name -> (its dataclass, the env that reads it). Keys of a
# sub-section set away from their defaults on any other env would be ignored, so RunConfig refuses them.
TASK_SECTIONS: dict[str, tuple[type, str]] = {"paint": (PaintConfig, paint.ENV_ID), "recsim": (recsim.RecSimParams, recsim.ENV_ID)}


@dataclass(frozen=True)
class TaskConfig:
    """Which task to train on and how its episodes are cut (each key's meaning beside it).

    paint: PaintGym's own keys (``env: afterstate_rl/PaintGym-v0``; envs.paint.config.PaintConfig;
        its episodes are `max_episode_steps` long, default 50, for training and evaluation alike).
    recsim: RecSim's own keys (``env: afterstate_rl/RecSim-v0``; 20-step episodes;
        envs.recsim.RecSimParams: categories n, candidates K, catalogue_size M, score_skip,
        interest_step y, item_spread, interest_update). The catalogue is drawn from the run seed.
    """

    env: str = "Pendulum-v1"  # a task id: this project's (afterstate train --help) or any Gymnasium env id, `package.module:Id-v0`
    num_envs: int = 16  # parallel envs (one vector env; on Ray split over the env workers)
    max_episode_steps: int | None = None  # training episode length (a time limit, bootstrapped through); null: Gymnasium's default
    eval_max_episode_steps: int | None = None  # evaluation episode length; null: Gymnasium's default, so returns compare with other libraries
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)  # gym.make's keyword arguments (state-vector tasks)
    paint: PaintConfig = dataclasses.field(default_factory=PaintConfig)
    recsim: recsim.RecSimParams = dataclasses.field(default_factory=recsim.RecSimParams)

    def __post_init__(self) -> None:
        spec = task_spec(self.env)
        if not isinstance(self.env_kwargs, dict) or not all(isinstance(k, str) for k in self.env_kwargs):
            raise ValueError(f"env_kwargs={self.env_kwargs!r} must be a mapping of gym.make keyword arguments, e.g. {{ctrl_cost_weight: 0.1}}")
        if self.env_kwargs and spec.kind != "vector":
            raise ValueError(f"env_kwargs={self.env_kwargs!r} are gym.make's keyword arguments of a state-vector task; "
                             f"env {self.env!r} has keys of its own (afterstate config --env {self.env})")
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        for name in ("max_episode_steps", "eval_max_episode_steps"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1 or null, got {value}")
        if self.is_paint:
            self.paint.check_data_path()
            if self.eval_max_episode_steps is not None and self.eval_max_episode_steps != self.max_episode_steps:
                raise ValueError("PaintGym evaluates with the training episode length; leave eval_max_episode_steps unset")
        if self.is_recsim:
            for name in ("max_episode_steps", "eval_max_episode_steps"):
                if getattr(self, name) not in (None, recsim.EPISODE_STEPS):
                    raise ValueError(f"{name}={getattr(self, name)}: RecSim episodes are {recsim.EPISODE_STEPS} steps (Table 4); leave it unset")

    def unread_sections(self) -> dict[str, Any]:
        """The sub-sections this task does not read, name -> its settings here."""
        return {name: getattr(self, name) for name, (_, env_id) in TASK_SECTIONS.items() if env_id != self.env}

    @property
    def is_paint(self) -> bool:
        return self.env == paint.ENV_ID

    @property
    def is_recsim(self) -> bool:
        return self.env == recsim.ENV_ID

    @property
    def episode_steps(self) -> int:
        """PaintGym's episode length."""
        return self.max_episode_steps or PAINT_EPISODE_STEPS

    def spec(self) -> TaskSpec:
        """What the learners may know about this task, with its options applied."""
        if self.is_paint:
            return paint_spec(self.episode_steps)
        return recsim_spec(self.recsim) if self.is_recsim else task_spec(self.env)


def make_vector(
    task_id: str, num_envs: int, seed: int, max_episode_steps: int | None = None, env_kwargs: dict[str, Any] | None = None
) -> gym.vector.VectorEnv:
    """A synchronous vector env of `num_envs` copies of `task_id`, reset with seeds seed..seed+n-1.

    The first reset is not done here: call `reset(seed=seed)`, which Gymnasium's vector env turns
    into seeds seed, seed + 1, ... for the sub-envs (the kinds' collectors do).
    """
    task_spec(task_id)
    env = gym.make_vec(
        task_id,
        num_envs=num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
        wrappers=[lambda e: gym.wrappers.RescaleAction(e, np.float32(-1.0), np.float32(1.0))],
        **({} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}),
        **(env_kwargs or {}),
    )
    env.action_space.seed(seed)
    return env


def make_eval_vector(task: TaskConfig, num_episodes: int, seed: int) -> gym.vector.VectorEnv:
    """An evaluation env: one sub-env per episode, so an evaluation is one batched rollout."""
    return make_vector(task.env, num_episodes, seed, task.eval_max_episode_steps, task.env_kwargs)


def real_next_obs(next_obs: np.ndarray, terminated: np.ndarray, truncated: np.ndarray, info: dict) -> np.ndarray:
    """s₁ for every sub-env: the returned obs, or `final_obs` where the episode just ended."""
    done = terminated | truncated
    if not done.any():
        return next_obs
    out = next_obs.copy()
    for i in np.flatnonzero(done):
        out[i] = info["final_obs"][i]
    return out
