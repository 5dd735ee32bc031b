"""The task seam: one object per kind of task, the only code that knows its observation layout.

A `TaskKind` makes its vector envs, collects chunks of transitions with a given policy (the one
collection loop, used by the local runtime and by every Ray env worker), describes its replay
storage and evaluates a policy. Runtimes hold a TaskKind and never ask which task it is; a new
kind (RecSim's candidate sets) is a new class registered in `KINDS`, touching no runtime file.

Kinds:
  "vector"      state-vector tasks (Pendulum, MuJoCo): float32 observation vectors.
  "canvas"      PaintGym: canvases and targets as uint8 images, targets stored by data-set index.
  "candidates"  RecSim: the user and K candidate items in one flat vector; the action is a
                candidate's index, and replay stores the chosen item's representation as the action.

A policy, to this module, is any callable `act(obs (N, *obs_shape) float32) -> actions`: (N, act_dim)
in [-1, 1] for continuous kinds, (N,) candidate indices for "candidates" (learners' `act`);
`None` means uniform random actions (warm-up).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import gymnasium as gym
import numpy as np
import torch

from afterstate_rl.envs import paint, recsim
from afterstate_rl.envs.tasks import PAINT_EPISODE_STEPS, TaskConfig, TaskSpec, make_eval_vector, make_vector, real_next_obs, task_spec

Act = Callable[[np.ndarray], np.ndarray]
FieldSpec = dict[str, tuple[tuple[int, ...], np.dtype]]
GRID_IMAGES = 20  # targets shown in each PaintGym evaluation's PNG


class NonFiniteTransitionError(RuntimeError):
    """An env emitted NaN or inf; the transition never reaches replay."""


class UnknownTaskKindError(ValueError):
    pass


@dataclass(frozen=True)
class Chunk:
    """Transitions of `steps` consecutive vector steps of one source, time-major: row k is lane
    k % lanes of vector step k // lanes. `rows` maps field name -> (steps·lanes, ...) array, the
    fields of the kind's storage spec; `source` identifies the producer (an env worker)."""

    rows: dict[str, np.ndarray]
    lanes: int
    source: int = 0

    def __len__(self) -> int:
        return len(self.rows["action"])


@dataclass(frozen=True)
class VectorStorage:
    """Replay layout of state-vector tasks: a ring array per field (ReplayBuffer)."""

    fields: FieldSpec


@dataclass(frozen=True, eq=False)
class CanvasStorage:
    """Replay layout of PaintGym: canvases stored once in a frame ring, targets as indices into
    `targets` (N, H, W, 3) uint8 (CanvasReplay). `max_lanes`: the most lanes one chunk carries."""

    canvas_shape: tuple[int, int, int]
    act_dim: int
    targets: np.ndarray
    episode_steps: int
    max_lanes: int


@dataclass
class Evaluation:
    """Deterministic episodes of a policy: `returns` (N,), further scalar `metrics` of the kind
    (PaintGym: relative_l2, L_T / L_0) and `figure` (targets, final canvases) if the kind draws one."""

    returns: np.ndarray
    metrics: dict[str, float] = field(default_factory=dict)
    figure: tuple[np.ndarray, np.ndarray] | None = None


def transition_fields(obs_dim: int, act_dim: int) -> FieldSpec:
    """(s, a, r, s₁, d₁) of a vector-observation task, float32 throughout; d₁ = terminated."""
    f32 = np.dtype(np.float32)
    return {"obs": ((obs_dim,), f32), "action": ((act_dim,), f32), "reward": ((), f32),
            "next_obs": ((obs_dim,), f32), "terminated": ((), f32)}


class Collector:
    """Steps one vector env with a policy and returns its transitions as Chunks.

    Keeps the current observations and each lane's running return between calls; finished
    episodes' returns accumulate until `pop_returns()`. Non-finite observations or rewards raise
    NonFiniteTransitionError naming the lane and the env step, before anything is returned.
    """

    def __init__(self, env: gym.vector.VectorEnv, seed: int, source: int = 0) -> None:
        self.env, self.source = env, source
        self.lanes = env.num_envs
        self.act_dim = int(np.prod(env.single_action_space.shape))
        self.rng = np.random.default_rng(seed)
        self.env_steps = 0
        self.episode_return = np.zeros(self.lanes)
        self._finished: list[float] = []
        self._reset(seed)

    # What differs per kind:
    def _reset(self, seed: int) -> None:
        raise NotImplementedError

    def _policy_obs(self) -> np.ndarray:
        raise NotImplementedError

    def _step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """One vector step: (this step's rows, done flags); advances the current observation."""
        raise NotImplementedError

    def _random_action(self) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, (self.lanes, self.act_dim)).astype(np.float32)

    def _policy_action(self, act: Act) -> np.ndarray:
        return np.asarray(act(self._policy_obs()), np.float32)

    def collect(self, act: Act | None, steps: int) -> Chunk:
        """`steps` vector steps (steps·lanes transitions); `act=None` acts uniformly at random."""
        parts = []
        for _ in range(steps):
            action = self._random_action() if act is None else self._policy_action(act)
            rows, done = self._step(action)
            parts.append(rows)
            self.episode_return += rows["reward"]
            if done.any():
                self._finished.extend(self.episode_return[done].tolist())
                self.episode_return[done] = 0.0
            self.env_steps += self.lanes
        rows = parts[0] if steps == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        return Chunk(rows, self.lanes, self.source)

    def pop_returns(self) -> list[float]:
        """Returns of the episodes that ended since the last call."""
        finished, self._finished = self._finished, []
        return finished

    def rng_state(self) -> dict:
        return self.rng.bit_generator.state

    def set_rng_state(self, state: dict) -> None:
        self.rng.bit_generator.state = state

    def state(self) -> dict:
        """Everything a resumed run needs to continue exactly where this collector is: its RNG,
        the running episode returns and, where the kind can read them (`env_state`), the envs'
        own states. Plain containers and tensors (what `torch.load(weights_only=True)` reads)."""
        return {"rng": self.rng_state(), "episode_return": self.episode_return.tolist(), "env_steps": self.env_steps,
                "finished": list(self._finished), "env": self.env_state()}

    def load_state(self, state: dict) -> bool:
        """Continue from `state()`; True if the envs were restored too (an exact resume), False if
        they go on from the fresh episodes they were reset to (the kind cannot read their state)."""
        self.set_rng_state(state["rng"])
        if state.get("env") is None or not self.set_env_state(state["env"]):
            return False
        self.episode_return = np.asarray(state["episode_return"], np.float64)
        self.env_steps, self._finished = int(state["env_steps"]), list(state["finished"])
        return True

    def env_state(self) -> dict | None:
        """The envs' states (simulator, RNG, time limit), or None where this kind cannot read them."""
        return None

    def set_env_state(self, state: dict) -> bool:
        return False

    def _non_finite(self, bad: np.ndarray, what: str) -> NonFiniteTransitionError:
        lane = int(np.flatnonzero(bad)[0])
        return NonFiniteTransitionError(f"source {self.source} env {lane} emitted a non-finite {what} at its env step {self.env_steps}")


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit | None:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            return env
        env = env.env
    return None


def _simulator_state(env: gym.Env) -> dict | None:
    """A sub-env's physical state, exactly: MuJoCo's qpos, qvel, act, warm start and time
    (the solver starts from qacc_warmstart, so it is part of the state), Pendulum's (θ, θ̇) and
    last torque; None for an env this does not know."""
    data = getattr(env, "data", None)
    if data is not None and hasattr(env, "set_state"):
        return {"mujoco": {k: np.asarray(getattr(data, k)).tolist() for k in ("qpos", "qvel", "act", "qacc_warmstart")} | {"time": float(data.time)}}
    if type(env).__name__ == "PendulumEnv":
        return {"pendulum": {"state": np.asarray(env.state).tolist(), "last_u": None if env.last_u is None else float(env.last_u)}}
    return None


def _set_simulator_state(env: gym.Env, state: dict) -> None:
    if "mujoco" in state:
        s = state["mujoco"]
        env.set_state(np.asarray(s["qpos"]), np.asarray(s["qvel"]))
        env.data.act[:] = s["act"]
        env.data.qacc_warmstart[:] = s["qacc_warmstart"]
        env.data.time = s["time"]
    else:
        env.state = np.asarray(state["pendulum"]["state"])
        env.last_u = state["pendulum"]["last_u"]


class VectorCollector(Collector):
    def _reset(self, seed: int) -> None:
        self.obs = self.env.reset(seed=seed)[0].astype(np.float32)

    def env_state(self) -> dict | None:
        lanes = []
        for sub in getattr(self.env, "envs", None) or []:  # a synchronous vector env's sub-envs
            simulator, limit = _simulator_state(sub.unwrapped), _time_limit(sub)
            if simulator is None:
                return None
            lanes.append({"simulator": simulator, "np_random": sub.unwrapped.np_random.bit_generator.state,
                          "elapsed_steps": None if limit is None else limit._elapsed_steps})
        return {"lanes": lanes, "obs": self.obs.tolist()} if lanes else None

    def set_env_state(self, state: dict) -> bool:
        envs = getattr(self.env, "envs", None) or []
        if len(envs) != len(state["lanes"]):
            return False
        for sub, lane in zip(envs, state["lanes"]):
            _set_simulator_state(sub.unwrapped, lane["simulator"])
            sub.unwrapped.np_random.bit_generator.state = lane["np_random"]
            limit = _time_limit(sub)
            if limit is not None and lane["elapsed_steps"] is not None:
                limit._elapsed_steps = lane["elapsed_steps"]
        self.obs = np.asarray(state["obs"], np.float32)
        return True

    def _policy_obs(self) -> np.ndarray:
        return self.obs

    def _step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        next_obs = next_obs.astype(np.float32, copy=False)
        final_obs = real_next_obs(next_obs, terminated, truncated, info).astype(np.float32, copy=False)
        if not np.isfinite(reward).all():
            raise self._non_finite(~np.isfinite(reward), "reward")
        bad = ~np.isfinite(final_obs).all(1) | ~np.isfinite(next_obs).all(1)
        if bad.any():
            raise self._non_finite(bad, "observation")
        rows = {"obs": self.obs, "action": action, "reward": reward.astype(np.float32),
                "next_obs": final_obs, "terminated": terminated.astype(np.float32)}
        self.obs = next_obs
        return rows, terminated | truncated


class CanvasCollector(Collector):
    """PaintGym rows: canvases as uint8, the target as its index, s₁'s canvas from `final_obs`
    where an episode just ended (same-step autoreset)."""

    def __init__(self, env: gym.vector.VectorEnv, seed: int, source: int = 0, episode_steps: int = PAINT_EPISODE_STEPS) -> None:
        self.episode_steps = episode_steps
        super().__init__(env, seed, source)

    def _reset(self, seed: int) -> None:
        self.obs, info = self.env.reset(seed=seed)
        self.target_index = info["target_index"]

    def env_state(self) -> dict | None:
        return {"paint": self.env.unwrapped.get_state()}

    def set_env_state(self, state: dict) -> bool:
        env = self.env.unwrapped
        env.set_state(state["paint"])
        self.obs, self.target_index = env.observation(), env.target_index.copy()
        return True

    def _policy_obs(self) -> np.ndarray:
        return planes(self.obs, self.episode_steps)

    def _step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        if not np.isfinite(reward).all():
            raise self._non_finite(~np.isfinite(reward), "reward")
        done = terminated | truncated
        next_canvas = np.where(done[:, None, None, None], info["final_obs"]["canvas"], next_obs["canvas"]) if done.any() else next_obs["canvas"]
        rows = {"canvas": self.obs["canvas"], "next_canvas": next_canvas, "target_index": self.target_index,
                "step": np.asarray(self.obs["step"], np.int64), "action": action, "reward": reward.astype(np.float32),
                "terminated": terminated.astype(np.float32)}
        self.obs, self.target_index = next_obs, info["target_index"]
        return rows, done


class CandidateCollector(Collector):
    """RecSim rows: (s, a, r, s₁, d₁) flat vectors with a = the chosen item's representation (d,),
    so learners score (state, item) pairs without knowing catalogue indices."""

    def __init__(self, env: gym.vector.VectorEnv, seed: int, source: int = 0) -> None:
        super().__init__(env, seed, source)
        self.candidates = env.single_action_space.n
        self.act_dim = env.unwrapped.params.categories

    def _reset(self, seed: int) -> None:
        self.obs = self.env.reset(seed=seed)[0]

    def _random_action(self) -> np.ndarray:
        return self.rng.integers(self.candidates, size=self.lanes)

    def _policy_action(self, act: Act) -> np.ndarray:
        return np.asarray(act(self.obs)).reshape(self.lanes)

    def _policy_obs(self) -> np.ndarray:
        return self.obs

    def env_state(self) -> dict | None:
        return {"recsim": self.env.unwrapped.get_state(), "obs": self.obs.tolist()}

    def set_env_state(self, state: dict) -> bool:
        self.env.unwrapped.set_state(state["recsim"])
        self.obs = np.asarray(state["obs"], np.float32)
        return True

    def _step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        _, items = recsim.split_observation(self.obs, self.candidates, self.act_dim)
        done = terminated | truncated
        final_obs = np.where(done[:, None], info["final_obs"], next_obs) if done.any() else next_obs
        rows = {"obs": self.obs, "action": items[np.arange(self.lanes), np.asarray(action, np.int64)], "reward": reward,
                "next_obs": final_obs, "terminated": terminated.astype(np.float32)}
        self.obs = next_obs
        return rows, done


def canvas_batch_planes(batch: Any, episode_steps: int) -> Any:
    """A canvas Batch as the learners see it: obs, next_obs (B, H, W, 3) uint8 canvases with
    extras target (B, H, W, 3) and step (B,) become (B, 7, H, W) float32 planes, on the batch's
    device. Replays and Ray carry the compact uint8 form (~30 KB per 64×64 transition instead of
    ~230 KB of planes); `Batch.to(device)` calls this there, after the move."""
    target, step = batch.extras["target"], batch.extras["step"]
    return batch.replace(obs=paint.observation_planes(batch.obs, target, step, episode_steps),
                         next_obs=paint.observation_planes(batch.next_obs, target, step + 1, episode_steps), extras={}, decode=None)


def planes(obs: dict[str, np.ndarray], episode_steps: int) -> np.ndarray:
    """PaintGym observations as the learners' (N, 7, S, S) float32 planes."""
    return paint.observation_planes(torch.from_numpy(obs["canvas"]), torch.from_numpy(obs["target"]),
                                    torch.from_numpy(np.asarray(obs["step"])), episode_steps).numpy()


def evaluate_vector(act: Act, env: gym.vector.VectorEnv, seed: int) -> np.ndarray:
    """One deterministic episode per sub-env of `env`; their undiscounted returns (N,)."""
    obs, _ = env.reset(seed=seed)
    returns = np.zeros(env.num_envs)
    done = np.zeros(env.num_envs, dtype=bool)
    while not done.all():
        obs, reward, terminated, truncated, _ = env.step(act(obs.astype(np.float32)))
        returns += np.where(done, 0.0, reward)
        done |= terminated | truncated
    return returns


def relative_l2(targets: np.ndarray, canvases: np.ndarray) -> np.ndarray:
    """L_T / L_0 per image: the final canvas's mean squared error over the blank canvas's, (N,)."""
    t, c = targets.astype(np.float64) / 255.0, canvases.astype(np.float64) / 255.0
    return ((c - t) ** 2).reshape(len(t), -1).mean(1) / ((t**2).reshape(len(t), -1).mean(1) + 1e-8)


class TaskKind(Protocol):
    """What runtimes may ask of a task. `obs_shape`: (obs_dim,) or (C, H, W) as the learners see
    observations; `act_dim`: action size; `spec`: what learners may know (termination, GT models)."""

    config: TaskConfig
    obs_shape: tuple[int, ...]
    act_dim: int
    spec: TaskSpec
    supports_video: bool

    def make_vector(self, num_envs: int, seed: int) -> gym.vector.VectorEnv: ...
    def make_eval_env(self, episodes: int, seed: int) -> gym.vector.VectorEnv: ...
    def collector(self, env: gym.vector.VectorEnv, seed: int, source: int = 0) -> Collector: ...
    def storage(self, max_lanes: int) -> VectorStorage | CanvasStorage: ...
    def evaluate(self, act: Act, env: gym.vector.VectorEnv, seed: int, frames: list | None = None) -> Evaluation: ...
    def learner_obs(self, obs: Any) -> np.ndarray: ...  # observations as the env returns them -> as the learners see them
    def save_figure(self, path: Path, evaluation: Evaluation) -> None: ...
    def learned_reward(self) -> Any | None: ...  # relabel(batch), update(batch) -> metrics, weights()/load_weights() (env workers), state_dict()


class VectorTask:
    """Pendulum and the MuJoCo suite: Box observations, same-step autoreset vector envs."""

    supports_video = False

    def __init__(self, config: TaskConfig, seed: int = 0, device: str = "cpu") -> None:
        self.config = config
        self.spec = task_spec(config.env)
        probe = gym.make(config.env, **config.env_kwargs)
        obs_space, act_space = probe.observation_space, probe.action_space
        probe.close()
        if not isinstance(obs_space, gym.spaces.Box) or not isinstance(act_space, gym.spaces.Box):
            raise UnknownTaskKindError(f"task kind 'vector' needs Box observation and action spaces, {config.env} has {obs_space} and {act_space}")
        self.obs_shape = (int(np.prod(obs_space.shape)),)
        self.act_dim = int(np.prod(act_space.shape))

    def make_vector(self, num_envs: int, seed: int) -> gym.vector.VectorEnv:
        return make_vector(self.config.env, num_envs, seed, self.config.max_episode_steps, self.config.env_kwargs)

    def make_eval_env(self, episodes: int, seed: int) -> gym.vector.VectorEnv:
        return make_eval_vector(self.config, episodes, seed)

    def collector(self, env: gym.vector.VectorEnv, seed: int, source: int = 0) -> Collector:
        return VectorCollector(env, seed, source)

    def storage(self, max_lanes: int) -> VectorStorage:
        return VectorStorage(transition_fields(self.obs_shape[0], self.act_dim))

    def memory_estimate(self, buffer_size: int, max_lanes: int, dataset_copies: int = 1) -> dict[str, int | bool]:
        return vector_memory_estimate(transition_fields(self.obs_shape[0], self.act_dim), buffer_size)

    def evaluate(self, act: Act, env: gym.vector.VectorEnv, seed: int, frames: list | None = None) -> Evaluation:
        return Evaluation(evaluate_vector(act, env, seed))

    def learner_obs(self, obs: Any) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)

    def save_figure(self, path: Path, evaluation: Evaluation) -> None:
        pass

    def learned_reward(self) -> None:
        return None


def canvas_frame_count(capacity: int, episode_steps: int, max_lanes: int) -> int:
    """Frames in the canvas replay's ring (afterstate_rl/replay/canvas.py) of `capacity` transitions:
    one per transition, one more per episode (its first canvas), and slack for the lanes in flight."""
    return capacity + math.ceil(capacity / episode_steps) + 5 * max_lanes + 1


def canvas_row_bytes(act_dim: int) -> int:
    """Bytes of one transition of the canvas replay besides its frames: canvas id, next id,
    target index and step (int64), the action, reward and terminated (float32)."""
    return 8 * 4 + 4 * act_dim + 4 + 4


def paint_memory_estimate(task: TaskConfig, buffer_size: int, images: paint.ImageSet, max_lanes: int | None = None,
                          dataset_copies: int = 1) -> dict[str, int | bool]:
    """Bytes a PaintGym run keeps in RAM for its replay and its target images.

    The replay (afterstate_rl/replay/canvas.py's layout, computed the same way): a ring of
    F = buffer_size + ceil(buffer_size / episode_steps) + 5·max_lanes + 1 uint8 canvases, and per
    transition four int64 (canvas id, next id, target index, step) and the float32 action, reward
    and terminated. The images count `dataset_copies` times (one per process that loads them), and
    at 0 when memory-mapped from the image cache (page cache: shared, and the kernel evicts it).
    Networks, batches and the renderer's buffers are not counted. Keys: replay_bytes,
    dataset_bytes (the images' size, however held), dataset_mapped, dataset_ram_bytes and
    ram_bytes (replay + dataset_ram_bytes, what a run is checked against), and the replay's
    linear form, replay_fixed_bytes + buffer_size · replay_bytes_per_transition (at most one
    frame more than replay_bytes), from which a runtime finds the largest buffer that fits."""
    lanes = task.num_envs if max_lanes is None else max_lanes
    frame = task.paint.canvas_size * task.paint.canvas_size * 3
    row = canvas_row_bytes(paint.STROKE_DIM * task.paint.strokes_per_step)
    replay = canvas_frame_count(buffer_size, task.episode_steps, lanes) * frame + buffer_size * row
    mapped = images.mapped
    in_ram = 0 if mapped else images.nbytes * dataset_copies
    return {"replay_bytes": replay, "dataset_bytes": images.nbytes, "dataset_mapped": mapped,
            "dataset_ram_bytes": in_ram, "ram_bytes": replay + in_ram, "replay_fixed_bytes": (5 * lanes + 2) * frame,
            "replay_bytes_per_transition": frame * (1 + 1 / task.episode_steps) + row}


def vector_memory_estimate(fields: "FieldSpec", buffer_size: int) -> dict[str, int | bool]:
    """Bytes a state-vector task's replay keeps in RAM: one ring array per field of `fields`
    (afterstate_rl/replay/buffer.py's layout), `buffer_size` rows. The keys of `paint_memory_estimate`."""
    row = sum(int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize for shape, dtype in fields.values())
    replay = buffer_size * row
    return {"replay_bytes": replay, "dataset_bytes": 0, "dataset_mapped": False, "dataset_ram_bytes": 0, "ram_bytes": replay,
            "replay_fixed_bytes": 0, "replay_bytes_per_transition": row}


class CanvasTask:
    """PaintGym: the native batched env over the run's target images (train split for training,
    held-out test split for evaluation), canvases in replay stored once."""

    supports_video = True

    def __init__(self, config: TaskConfig, seed: int = 0, device: str = "cpu") -> None:
        self.config, self.device, self.seed = config, device, seed
        self.episode_steps = config.episode_steps
        # reward="wgan": one discriminator, trained alongside, rewards the envs and imagined steps.
        self.wgan = paint.WGANReward(device, target_tau=config.paint.wgan_target_tau) if config.paint.reward == "wgan" else None
        self.spec = config.spec()
        if self.wgan is not None:
            self.spec = dataclasses.replace(self.spec, gt_transition_reward=self._wgan_planes_reward)
        size = config.paint.canvas_size
        self.obs_shape = (7, size, size)
        self.act_dim = paint.STROKE_DIM * config.paint.strokes_per_step

    @functools.cached_property
    def images(self) -> paint.ImageSet:
        """The run's target images, loaded on first use: learners, which need only the shapes and
        the spec, never read the data set. mnist, cub and folder are read-only memmaps of the
        image cache (envs.paint.datasets), so consumers index them and read only what they use."""
        c = self.config.paint
        return paint.load_images(c.dataset, c.data_path, c.canvas_size, seed=self.seed, limit=c.dataset_limit)

    def memory_estimate(self, buffer_size: int, max_lanes: int, dataset_copies: int = 1) -> dict[str, int | bool]:
        """`paint_memory_estimate` of this task's replay and images (loads the images: a cached
        data set is only mapped, so this costs about one image of RAM)."""
        return paint_memory_estimate(self.config, buffer_size, self.images, max_lanes, dataset_copies)

    def _wgan_planes_reward(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        return self.wgan.reward(obs[:, :3], next_obs[:, :3], obs[:, 3:6])

    def _env(self, num_envs: int, images: np.ndarray) -> gym.vector.VectorEnv:
        c = self.config.paint
        with warnings.catch_warnings():  # a cached data set is a read-only memmap, which torch never writes
            warnings.filterwarnings("ignore", "The given NumPy array is not writable", UserWarning)
            env = paint.PaintVectorEnv(num_envs, episode_steps=self.episode_steps, strokes_per_step=c.strokes_per_step, images=images,
                                       device=self.device, reward=c.reward, wgan=self.wgan)
        return gym.wrappers.vector.RescaleAction(env, np.float32(-1.0), np.float32(1.0))

    def make_vector(self, num_envs: int, seed: int) -> gym.vector.VectorEnv:
        return self._env(num_envs, self.images.train)

    def make_eval_env(self, episodes: int, seed: int) -> gym.vector.VectorEnv:
        return self._env(episodes, self.images.test)

    def collector(self, env: gym.vector.VectorEnv, seed: int, source: int = 0) -> Collector:
        return CanvasCollector(env, seed, source, self.episode_steps)

    def storage(self, max_lanes: int) -> CanvasStorage:
        size = self.config.paint.canvas_size
        return CanvasStorage((size, size, 3), self.act_dim, self.images.train, self.episode_steps, max_lanes)

    def learner_obs(self, obs: Any) -> np.ndarray:
        """PaintGym's dict observations (batched, or one) as (N, 7, S, S) (or (7, S, S)) planes."""
        if np.ndim(obs["canvas"]) == 3:
            return planes({k: np.asarray(v)[None] for k, v in obs.items()}, self.episode_steps)[0]
        return planes(obs, self.episode_steps)

    def evaluate(self, act: Act, env: gym.vector.VectorEnv, seed: int, frames: list | None = None) -> Evaluation:
        """One deterministic episode per lane on test targets 0..N−1 (cycled); a return is
        1 − L_T / L_0. With `frames`, lane 0's canvas after every step is appended to it."""
        base = env.unwrapped
        chosen = np.arange(env.num_envs) % len(base.images)
        obs, _ = env.reset(seed=seed, options={"target_index": chosen})
        returns = np.zeros(env.num_envs)
        for _ in range(self.episode_steps):
            obs, reward, terminated, truncated, info = env.step(act(planes(obs, self.episode_steps)))
            returns += reward
            if frames is not None:
                frames.append(info["final_obs"]["canvas"][0] if terminated[0] else obs["canvas"][0])
        targets, canvases = base.images[chosen], info["final_obs"]["canvas"]
        relative = relative_l2(targets, canvases)
        metrics = {"relative_l2": float(relative.mean()), "relative_l2_std": float(relative.std())}
        if self.wgan is not None:
            metrics.update(self._discriminator_scores(targets, canvases))
        return Evaluation(returns, metrics, (targets, canvases))

    def _discriminator_scores(self, targets: np.ndarray, canvases: np.ndarray) -> dict[str, float]:
        """The run's own discriminator on the final canvases, D(C_T, I), and on the targets
        themselves, D(I, I) (its "real" score): only the gap is comparable across runs, each of
        which trains its own D."""
        def floats(images: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(images)).to(self.device).permute(0, 3, 1, 2).float() / 255.0

        target, canvas = floats(targets), floats(canvases)
        with torch.no_grad():
            final, real = self.wgan.discriminator(canvas, target), self.wgan.discriminator(target, target)
        return {"discriminator_final": float(final.mean()), "discriminator_target": float(real.mean()),
                "discriminator_gap": float((real - final).mean())}

    def save_figure(self, path: Path, evaluation: Evaluation) -> None:
        """Targets over final canvases, the paper's Fig. 3."""
        targets, canvases = evaluation.figure
        paint.save_grid(path, targets[:GRID_IMAGES], canvases[:GRID_IMAGES])

    def learned_reward(self) -> "PlanesWGAN | None":
        """A reward trained alongside the agent (WGAN-GP's discriminator), or None."""
        return PlanesWGAN(self.wgan) if self.wgan is not None else None


class PlanesWGAN:
    """PaintGym's WGAN-GP reward as runtimes drive it: one discriminator step per agent update on
    the batch's planes (painted canvases C₁ against their targets I)."""

    def __init__(self, wgan: paint.WGANReward) -> None:
        self.wgan = wgan

    @property
    def updates(self) -> int:
        return self.wgan.updates

    def update(self, batch: Any) -> dict[str, torch.Tensor]:
        return self.wgan.update(batch.next_obs[:, :3], batch.obs[:, 3:6])

    def train_with(self, agent_update: Callable[[Any], dict], batch: Any) -> dict:
        """One learning step of both runtimes: the batch relabelled with the current reward, the
        agent's update on it, then the discriminator's own step on it; their metrics together."""
        batch = self.relabel(batch)
        return {**agent_update(batch), **self.update(batch)}

    def relabel(self, batch: Any) -> Any:
        """The batch with its rewards recomputed by the current (target) discriminator from the stored
        (C, C₁, I), as Learning to Paint does: every agent learns the same, current reward (the
        one stored at collection came from an older discriminator, and AS agents' imagined
        rewards come from the current one)."""
        with torch.no_grad():
            reward = self.wgan.reward(batch.obs[:, :3], batch.next_obs[:, :3], batch.obs[:, 3:6])
        return dataclasses.replace(batch, reward=reward.to(batch.reward.dtype))

    def weights(self) -> dict:
        """What env workers load to pay their rewards (the target discriminator)."""
        return self.wgan.target_weights()

    def load_weights(self, state: dict) -> None:
        self.wgan.load_target_weights(state)

    def state_dict(self) -> dict:
        return self.wgan.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.wgan.load_state_dict(state)


def greedy_affinity(candidates: int, item_dim: int) -> Act:
    """The oracle recommender: the candidate of highest ⟨e_u, e_i⟩ (the click score; it ignores
    how a click moves the interest), the ceiling a learned recommender is compared with."""
    def act(obs: np.ndarray) -> np.ndarray:
        user, items = recsim.split_observation(obs, candidates, item_dim)
        return np.einsum("nd,nkd->nk", user, items).argmax(1)
    return act


class CandidateTask:
    """RecSim: the batched numpy users (envs.recsim.RecSimVectorEnv) on one catalogue drawn from
    the run seed, shared by training and evaluation envs."""

    supports_video = False

    def __init__(self, config: TaskConfig, seed: int = 0, device: str = "cpu") -> None:
        self.config, self.seed = config, seed
        self.params = config.recsim
        self.spec = config.spec()
        self.catalogue = recsim.Catalogue.sample(self.params, seed)
        self.obs_shape = (self.params.observation_size,)
        self.act_dim = self.params.categories  # the stored action: the chosen item's representation

    def make_vector(self, num_envs: int, seed: int) -> gym.vector.VectorEnv:
        return recsim.RecSimVectorEnv(num_envs, self.params, catalogue=self.catalogue)

    def make_eval_env(self, episodes: int, seed: int) -> gym.vector.VectorEnv:
        return recsim.RecSimVectorEnv(episodes, self.params, catalogue=self.catalogue)

    def collector(self, env: gym.vector.VectorEnv, seed: int, source: int = 0) -> Collector:
        return CandidateCollector(env, seed, source)

    def storage(self, max_lanes: int) -> VectorStorage:
        return VectorStorage(transition_fields(self.obs_shape[0], self.act_dim))

    def memory_estimate(self, buffer_size: int, max_lanes: int, dataset_copies: int = 1) -> dict[str, int | bool]:
        return vector_memory_estimate(transition_fields(self.obs_shape[0], self.act_dim), buffer_size)

    def evaluate(self, act: Act, env: gym.vector.VectorEnv, seed: int, frames: list | None = None) -> Evaluation:
        """One episode per lane (clicks per episode), and on the same users the greedy-affinity
        oracle's and a uniformly random recommender's clicks as `greedy_return` and `random_return`."""
        rng = np.random.default_rng(seed)
        reference = {"greedy_return": greedy_affinity(self.params.candidates, self.params.categories),
                     "random_return": lambda obs: rng.integers(self.params.candidates, size=len(obs))}
        metrics = {name: float(evaluate_vector(policy, env, seed).mean()) for name, policy in reference.items()}
        return Evaluation(evaluate_vector(act, env, seed), metrics)

    def learner_obs(self, obs: Any) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)

    def save_figure(self, path: Path, evaluation: Evaluation) -> None:
        pass

    def learned_reward(self) -> None:
        return None


KINDS: dict[str, type] = {"vector": VectorTask, "canvas": CanvasTask, "candidates": CandidateTask}


def task_kind(config: TaskConfig, seed: int = 0, device: str = "cpu") -> TaskKind:
    """The TaskKind of `config.env` (its TaskSpec names the kind); `seed` picks data-set splits,
    `device` is where a kind renders (PaintGym) and keeps its learned reward."""
    name = task_spec(config.env).kind
    if name not in KINDS:
        raise UnknownTaskKindError(f"task {config.env!r} has kind {name!r}; known kinds: {', '.join(KINDS)}")
    return KINDS[name](config, seed, device)
