"""PaintGym (paper section 4.2): reconstruct a target image I by painting strokes on a canvas.

State s_t = (C_t, I, t), C_0 black. An action is k strokes of 13 values in [0, 1] (renderer.py
documents them); the transition renders them in order on C_t. Reward "l2" (the default; "wgan"
is D(C_{t+1}, I) − D(C_t, I) with the discriminator of wgan.py):

    r_t = (L_t − L_{t+1}) / L_0,   L_t = mean over pixels and channels of (C_t − I)², in [0, 1] units,

so an episode's return is 1 − L_T / L_0, the share of the blank canvas's error the painting
removed (Learning to Paint normalises by L_0 the same way). An episode is `episode_steps` steps
and its last step is terminal (`terminated`, never `truncated`): the step index is part of the
state and nothing follows step T, so a critic must not bootstrap past it (Learning to Paint
masks the value there too). A Gymnasium time limit shorter than the horizon would truncate.

Observations: {"canvas": (H, W, 3) uint8, "target": (H, W, 3) uint8, "step": t}; the canvas is
stored as uint8 after every step, so the observation *is* the state. `info["target_index"]` is
the target's index in the image array, which replay stores instead of the pixels.

`PaintVectorEnv` steps B canvases in one renderer call (Gymnasium's `vector_entry_point`, with
same-step autoreset: a finished episode's last observation is in `info["final_obs"]`);
`PaintEnv` is the single-env view registered as ``afterstate_rl/PaintGym-v0``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from afterstate_rl.envs.paint.datasets import load_images
from afterstate_rl.envs.paint.renderer import STROKE_DIM, render
from afterstate_rl.envs.paint.wgan import WGANReward

REWARDS = ("l2", "wgan")
ENV_ID = "afterstate_rl/PaintGym-v0"


def observation_planes(canvas: torch.Tensor, target: torch.Tensor, step: torch.Tensor, episode_steps: int) -> torch.Tensor:
    """The learners' view of a state: (B, 7, H, W) float32 — canvas and target RGB in [0, 1], then
    a constant plane t / episode_steps. canvas, target: (B, H, W, 3) uint8; step: (B,) int; on
    any device (the planes are made there)."""
    batch, height, width, _ = canvas.shape
    # Channels-last, the layout of the uint8 images and the one the conv networks compute in.
    planes = torch.empty(batch, 7, height, width, device=canvas.device, memory_format=torch.channels_last)
    planes[:, :3] = canvas.permute(0, 3, 1, 2)
    planes[:, 3:6] = target.permute(0, 3, 1, 2)
    planes[:, :6] /= 255.0
    planes[:, 6] = (step.float() / episode_steps)[:, None, None]
    return planes


def l2_distance(canvas: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L per image: mean squared difference, (B, 3, H, W) floats in [0, 1] -> (B,)."""
    return (canvas - target).pow(2).flatten(1).mean(1)


def l2_reward(canvas: torch.Tensor, next_canvas: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(L_t − L_{t+1}) / L_0 with the blank canvas's L_0 = mean(I²); (B, 3, H, W) -> (B,)."""
    blank = target.pow(2).flatten(1).mean(1)
    return (l2_distance(canvas, target) - l2_distance(next_canvas, target)) / (blank + 1e-8)


def quantise(canvas: torch.Tensor) -> torch.Tensor:
    """The canvas as the uint8 the env stores, (B, 3, H, W) in [0, 1]. The forward value is the
    env's exactly; the gradient passes straight through the rounding (its own is zero almost
    everywhere), so GT imagination is the env bit for bit and still differentiable."""
    rounded = (canvas * 255.0).round() / 255.0
    return rounded + (canvas - canvas.detach())


def planes_dynamics(planes: torch.Tensor, action: torch.Tensor, episode_steps: int) -> torch.Tensor:
    """GT f_trans on learner planes, the env's own transition: render the strokes of `action`
    (B, k·13) in [-1, 1] (the agents' normalised actions) on the canvas, quantise it as the env
    does, keep the target, advance the step plane (as `observation_planes` writes it)."""
    canvas = planes[:, :3]
    strokes = (action + 1.0) / 2.0
    for k in range(strokes.shape[1] // STROKE_DIM):
        canvas = render(canvas, strokes[:, k * STROKE_DIM : (k + 1) * STROKE_DIM])
    return next_planes(planes, quantise(canvas), episode_steps)


def next_planes(planes: torch.Tensor, next_canvas: torch.Tensor, episode_steps: int) -> torch.Tensor:
    """The next state's planes: `next_canvas` (B, 3, H, W), the same target, the step plane one
    step on; in the memory layout of `planes` (a cat would turn channels-last into contiguous,
    which every convolution then copies back)."""
    out = torch.empty_like(planes)
    out[:, :3] = next_canvas
    out[:, 3:6] = planes[:, 3:6]
    out[:, 6:7] = next_step_plane(planes[:, 6:7], episode_steps)
    return out


def next_step_plane(step_plane: torch.Tensor, episode_steps: int) -> torch.Tensor:
    """The step plane one step on, written as `observation_planes` writes it ((t + 1) / T, not
    t / T + 1 / T, which differs in the last bits)."""
    return ((step_plane * episode_steps).round() + 1.0) / episode_steps


def planes_terminated(next_planes: torch.Tensor) -> torch.Tensor:
    """Whether a (possibly imagined) next state is the last of its episode: its step plane is 1."""
    return next_planes[:, 6, 0, 0] >= 1.0 - 1e-6


def planes_transition_reward(planes: torch.Tensor, next_planes: torch.Tensor) -> torch.Tensor:
    """The L2 reward of going from `planes` to `next_planes` (same target), (B,)."""
    return l2_reward(planes[:, :3], next_planes[:, :3], planes[:, 3:6])


def planes_reward(planes: torch.Tensor, action: torch.Tensor, episode_steps: int) -> torch.Tensor:
    """GT f_rew on learner planes: the exact L2 reward of painting `action`."""
    return planes_transition_reward(planes, planes_dynamics(planes, action, episode_steps))


class PaintVectorEnv(gym.vector.VectorEnv):
    """B PaintGym envs stepped together: one renderer call per stroke for all canvases.

    images: (N, S, S, 3) uint8 targets; when None, `dataset`/`data_path`/`canvas_size`/`split`
    choose them through `datasets.load_images`. Each episode draws a target uniformly.
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, canvas_size: int = 64, episode_steps: int = 50, strokes_per_step: int = 1,
                 reward: str = "l2", dataset: str = "synthetic", data_path: str | None = None, split: str = "train",
                 images: np.ndarray | None = None, dataset_limit: int | None = None, device: str = "cpu",
                 max_episode_steps: int | None = None, wgan: "WGANReward | None" = None) -> None:
        if max_episode_steps is not None:  # gym.make's time-limit keyword means the episode length here
            episode_steps = max_episode_steps
        for name, value in (("num_envs", num_envs), ("episode_steps", episode_steps), ("strokes_per_step", strokes_per_step)):
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward={reward!r} is not one of {', '.join(REWARDS)}")
        # reward="wgan": D(C₁, I) − D(C, I) from `wgan`, which whoever trains the agent also trains.
        self.wgan = (wgan or WGANReward(device)) if reward == "wgan" else None
        if split not in ("train", "test"):
            raise ValueError(f"split={split!r} is not 'train' or 'test'")
        if images is None:
            image_set = load_images(dataset, data_path, canvas_size, limit=dataset_limit)
            images = image_set.train if split == "train" else image_set.test
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[3] != 3 or images.shape[1] != images.shape[2] or len(images) == 0:
            raise ValueError(f"images must be a non-empty (N, S, S, 3) uint8 array, got {images.dtype} {images.shape}")
        self.images = images  # (N, S, S, 3) uint8, possibly a memory-mapped file larger than RAM or the device
        self.num_envs, self.episode_steps, self.strokes_per_step = int(num_envs), int(episode_steps), int(strokes_per_step)
        self.size, self.device = images.shape[1], torch.device(device)
        image = spaces.Box(0, 255, (self.size, self.size, 3), np.uint8)
        self.single_observation_space = spaces.Dict({"canvas": image, "target": image, "step": spaces.Discrete(self.episode_steps + 1)})
        self.single_action_space = spaces.Box(0.0, 1.0, (STROKE_DIM * self.strokes_per_step,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rng = np.random.default_rng()
        self.canvas = torch.zeros(self.num_envs, 3, self.size, self.size, device=self.device)
        self.target_index = np.zeros(self.num_envs, np.int64)
        self.step_index = np.zeros(self.num_envs, np.int64)

    # ----- helpers -------------------------------------------------------------------------
    def _targets_float(self, index: np.ndarray) -> torch.Tensor:
        """The lanes' targets (B, 3, S, S) in [0, 1] on the device: only these images are read and moved."""
        return torch.from_numpy(self.images[index]).to(self.device).permute(0, 3, 1, 2).float() / 255.0

    def _observation(self, canvas: torch.Tensor, target_index: np.ndarray, step: np.ndarray) -> dict[str, np.ndarray]:
        pixels = (canvas * 255.0).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
        return {"canvas": pixels, "target": self.images[target_index], "step": step.copy()}

    def _new_episodes(self, mask: np.ndarray) -> None:
        n = int(mask.sum())
        self.target_index[mask] = self._rng.integers(0, len(self.images), n)
        self.step_index[mask] = 0
        self.canvas[torch.from_numpy(mask).to(self.device)] = 0.0

    def get_state(self) -> dict[str, Any]:
        """Everything that decides what the next steps do (canvases as the uint8 the agent sees,
        targets, step counters, the RNG that draws new targets), for an exact resume."""
        return {"canvas": (self.canvas * 255.0).round().to(torch.uint8).cpu(), "target_index": self.target_index.tolist(),
                "step_index": self.step_index.tolist(), "rng": self._rng.bit_generator.state}

    def set_state(self, state: dict[str, Any]) -> None:
        canvas = state["canvas"]
        if tuple(canvas.shape) != tuple(self.canvas.shape):
            raise ValueError(f"state canvas {tuple(canvas.shape)} does not fit this env's {tuple(self.canvas.shape)}")
        self.canvas = canvas.to(self.device).float() / 255.0
        self.target_index = np.asarray(state["target_index"], np.int64)
        self.step_index = np.asarray(state["step_index"], np.int64)
        self._rng.bit_generator.state = state["rng"]

    def observation(self) -> dict[str, np.ndarray]:
        """The current observation (what the last reset or step returned)."""
        return self._observation(self.canvas, self.target_index, self.step_index)

    # ----- the VectorEnv API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self.action_space.seed(seed)
        self._new_episodes(np.ones(self.num_envs, bool))
        if options and "target_index" in options:  # paint these targets (evaluation on fixed images)
            chosen = np.asarray(options["target_index"], np.int64)
            if chosen.shape != (self.num_envs,) or chosen.min() < 0 or chosen.max() >= len(self.images):
                raise ValueError(f"options['target_index'] must be {self.num_envs} indices in [0, {len(self.images)}), got {chosen}")
            self.target_index[:] = chosen
        return self._observation(self.canvas, self.target_index, self.step_index), {"target_index": self.target_index.copy()}

    def step(self, actions: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        strokes = torch.as_tensor(np.asarray(actions, np.float32), device=self.device)
        if strokes.shape != (self.num_envs, STROKE_DIM * self.strokes_per_step):
            raise ValueError(f"actions must be ({self.num_envs}, {STROKE_DIM * self.strokes_per_step}), got {tuple(strokes.shape)}")
        strokes = strokes.clamp(0.0, 1.0)
        target = self._targets_float(self.target_index)
        canvas = self.canvas
        for k in range(self.strokes_per_step):
            canvas = render(canvas, strokes[:, k * STROKE_DIM : (k + 1) * STROKE_DIM])
        canvas = (canvas * 255.0).round() / 255.0  # the state is the uint8 canvas the agent sees
        if self.wgan is None:
            reward = l2_reward(self.canvas, canvas, target)
        else:
            with torch.no_grad():
                reward = self.wgan.reward(self.canvas, canvas, target)
        reward = reward.cpu().numpy().astype(np.float32)
        self.canvas = canvas
        self.step_index += 1
        terminated = self.step_index >= self.episode_steps  # the horizon is part of the state: terminal
        truncated = np.zeros(self.num_envs, bool)
        info: dict[str, Any] = {"target_index": self.target_index.copy()}
        if terminated.any():
            final = self._observation(canvas, self.target_index, self.step_index)
            info["final_obs"] = final
            info["_final_obs"] = terminated.copy()
            info["final_target_index"] = self.target_index.copy()
            self._new_episodes(terminated)
            info["target_index"] = self.target_index.copy()
        return self._observation(self.canvas, self.target_index, self.step_index), reward, terminated, truncated, info


class PaintEnv(gym.Env):
    """One PaintGym env (``gym.make("afterstate_rl/PaintGym-v0", ...)``); same options as PaintVectorEnv."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, render_mode: str | None = None, **options: Any) -> None:
        self._vector = PaintVectorEnv(num_envs=1, **options)
        self.observation_space = self._vector.single_observation_space
        self.action_space = self._vector.single_action_space
        self.render_mode = render_mode

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        obs, info = self._vector.reset(seed=seed if seed is not None else int(self.np_random.integers(2**31)))
        return _first(obs), {"target_index": int(info["target_index"][0])}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        target_index = int(self._vector.target_index[0])
        obs, reward, terminated, truncated, info = self._vector.step(np.asarray(action, np.float32)[None])
        if terminated[0]:  # report the final state itself; the next episode starts at reset()
            obs = info["final_obs"]
        return _first(obs), float(reward[0]), bool(terminated[0]), False, {"target_index": target_index}

    def render(self) -> np.ndarray:
        return (self._vector.canvas[0] * 255).round().to(torch.uint8).permute(1, 2, 0).cpu().numpy()


def _first(obs: dict[str, np.ndarray]) -> dict[str, Any]:
    return {"canvas": obs["canvas"][0], "target": obs["target"][0], "step": int(obs["step"][0])}


GRID_LABEL_WIDTH = 56  # pixels of the left margin that names each row


def save_grid(path: str, targets: np.ndarray, canvases: np.ndarray, columns: int = 10) -> None:
    """A PNG like the paper's Fig. 3: each block is a row of targets over the row of their final
    canvases, each row named in a left margin ("target", "canvas"); targets, canvases (N, H, W, 3)
    uint8 RGB."""
    import cv2

    n, height, width, _ = targets.shape

    def labelled(row: np.ndarray, name: str) -> np.ndarray:
        margin = np.full((height, GRID_LABEL_WIDTH, 3), 255, np.uint8)
        scale = min(0.4, height / 60)
        cv2.putText(margin, name, (2, height // 2 + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
        return np.concatenate([margin, row], 1)

    blocks = []
    for start in range(0, n, columns):
        pad = np.zeros((columns - min(columns, n - start), height, width, 3), np.uint8)
        rows = [labelled(np.concatenate([*targets[start : start + columns], *pad], 1), "target"),
                labelled(np.concatenate([*canvases[start : start + columns], *pad], 1), "canvas")]
        blocks.append(np.concatenate(rows, 0))
    if not cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(blocks, 0), cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
