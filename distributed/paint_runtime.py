"""The local runtime on PaintGym: Algorithm 1 unchanged, with image observations and replay.
The helpers above `PaintRuntime` (env, replay rows, planes batches, evaluation) serve the Ray
actors too.

What differs from `LocalRuntime` is only what images need: the native batched env (one renderer
call per step for all canvases), a `CanvasReplay` that stores each canvas once and the target as
its data-set index, batches turned into the learners' (B, 7, S, S) planes, and an evaluation
that paints held-out targets, reports the final canvas's L2 relative to the blank canvas's and
writes the PNG grid of targets over final canvases (the paper's Fig. 3).
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from afterstate_rl.distributed.canvas_replay import CanvasReplay
from afterstate_rl.distributed.checkpoint import latest_checkpoint, load_agent_state
from afterstate_rl.distributed.config import RunConfig
from afterstate_rl.distributed.local import EVAL_SEED_OFFSET, LocalRuntime, env_dims, resolve_device
from afterstate_rl.envs import TaskConfig
from afterstate_rl.envs.paint import PaintVectorEnv, WGANReward, load_images, observation_planes, save_grid
from afterstate_rl.learners import Policy, build

GRID_IMAGES = 20  # targets shown in each evaluation's PNG


def paint_vector(task: TaskConfig, num_envs: int, images: np.ndarray, device: str = "cpu",
                 wgan: WGANReward | None = None) -> gym.vector.VectorEnv:
    """PaintGym's batched env over `images` (rendering on `device`), taking the agents' actions in
    [-1, 1]; with task.reward = "wgan", rewarded by `wgan` (a fresh discriminator if None)."""
    env = PaintVectorEnv(num_envs, episode_steps=task.episode_steps, strokes_per_step=task.strokes_per_step, images=images,
                         device=device, reward=task.reward, wgan=wgan)
    return gym.wrappers.vector.RescaleAction(env, np.float32(-1.0), np.float32(1.0))


def planes(obs: dict[str, np.ndarray], episode_steps: int) -> np.ndarray:
    return observation_planes(torch.from_numpy(obs["canvas"]), torch.from_numpy(obs["target"]),
                              torch.from_numpy(np.asarray(obs["step"])), episode_steps).numpy()


def transition_rows(obs: dict[str, np.ndarray], obs_target: np.ndarray, action: np.ndarray, next_obs: dict[str, np.ndarray],
                    reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray, info: dict) -> dict[str, np.ndarray]:
    """One vector step of PaintGym as CanvasReplay rows; s₁'s canvas is `final_obs`'s where an
    episode just ended (same-step autoreset). `obs_target`: the targets of `obs`."""
    done = terminated | truncated
    next_canvas = np.where(done[:, None, None, None], info["final_obs"]["canvas"], next_obs["canvas"]) if done.any() else next_obs["canvas"]
    return {"canvas": obs["canvas"], "next_canvas": next_canvas, "target_index": obs_target,
            "step": np.asarray(obs["step"], np.int64), "action": action.astype(np.float32, copy=False),
            "reward": reward.astype(np.float32), "terminated": terminated.astype(np.float32)}


def planes_batch(sample: dict[str, np.ndarray], episode_steps: int) -> dict[str, torch.Tensor]:
    """A CanvasReplay sample as the Agent's batch: (B, 7, S, S) planes for s and s₁."""
    # A sample that came through Ray is a read-only view of the object store; copy only those.
    tensor = {k: torch.from_numpy(np.require(v, requirements="CW")) for k, v in sample.items()}
    canvas, next_canvas, target, step = tensor["canvas"], tensor["next_canvas"], tensor["target"], tensor["step"]
    return {"obs": observation_planes(canvas, target, step, episode_steps),
            "next_obs": observation_planes(next_canvas, target, step + 1, episode_steps),
            "action": tensor["action"], "reward": tensor["reward"], "terminated": tensor["terminated"]}


def task_images(task: TaskConfig, seed: int):
    """The run's target images (train and held-out test splits)."""
    return load_images(task.dataset, task.data_path, task.canvas_size, seed=seed, limit=task.dataset_limit)


def canvas_replay(config: RunConfig, images: np.ndarray, max_lanes: int) -> CanvasReplay:
    size = config.task.canvas_size
    return CanvasReplay(config.runtime.buffer_size, (size, size, 3), 13 * config.task.strokes_per_step, images,
                        episode_steps=config.task.episode_steps, max_lanes=max_lanes)


def relative_l2(targets: np.ndarray, canvases: np.ndarray) -> np.ndarray:
    """L_T / L_0 per image: the final canvas's mean squared error over the blank canvas's, (N,)."""
    t, c = targets.astype(np.float64) / 255.0, canvases.astype(np.float64) / 255.0
    return ((c - t) ** 2).reshape(len(t), -1).mean(1) / ((t**2).reshape(len(t), -1).mean(1) + 1e-8)


def paint_evaluate(policy: Policy, env: gym.vector.VectorEnv, episode_steps: int, seed: int,
                   frames: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One deterministic episode per lane on test targets 0..N−1 (cycled): (returns (N,),
    targets (N, S, S, 3), final canvases (N, S, S, 3)). A return is 1 − L_T / L_0. With
    `frames`, lane 0's canvas after every step is appended to it."""
    base = env.unwrapped
    chosen = np.arange(env.num_envs) % len(base.images)
    obs, _ = env.reset(seed=seed, options={"target_index": chosen})
    returns = np.zeros(env.num_envs)
    for _ in range(episode_steps):
        obs, reward, terminated, truncated, info = env.step(policy.act(planes(obs, episode_steps), deterministic=True))
        returns += reward
        if frames is not None:
            frames.append(info["final_obs"]["canvas"][0] if truncated[0] else obs["canvas"][0])
    return returns, base.images[chosen], info["final_obs"]["canvas"]


def write_video(path: Path, target: np.ndarray, frames: list[np.ndarray], fps: int = 5) -> None:
    """An MP4 of one episode stroke by stroke: the target on the left, the canvas on the right."""
    import cv2

    height, width, _ = target.shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (2 * width, height))
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write the video {path}")
    for frame in frames:
        writer.write(cv2.cvtColor(np.concatenate([target, frame], 1), cv2.COLOR_RGB2BGR))
    writer.release()


def paint_evaluate_run(run_dir: Path, config: RunConfig, episodes: int, seed: int, video: Path | None = None) -> dict:
    """`afterstate eval` of a PaintGym run: its latest checkpoint paints `episodes` held-out
    targets; writes eval/checkpoint_step_<N>.json and .png (and `video`, an MP4 of episode 0)."""
    task = config.task
    images = task_images(task, config.runtime.seed)
    env = paint_vector(task, episodes, images.test)
    obs_shape, act_dim = env_dims(env)
    agent = build(config.algo, obs_shape, act_dim, task.spec())
    meta = {"algo": config.algo.algo, "env": task.env, "obs_dim": obs_shape, "act_dim": act_dim}
    ckpt = latest_checkpoint(run_dir, meta, lambda path: CanvasReplay.load(path, images.train))
    load_agent_state(agent, ckpt)
    if "wgan" in ckpt.runtime:
        env.unwrapped.wgan.load_state_dict(ckpt.runtime["wgan"])
    frames: list[np.ndarray] | None = [] if video is not None else None
    returns, targets, canvases = paint_evaluate(agent.policy, env, task.episode_steps, seed, frames)
    step = int(ckpt.runtime["env_step"])
    relative = relative_l2(targets, canvases)
    record = {"env_step": step, "episodes": episodes, "seed": seed, "mean": float(returns.mean()), "std": float(returns.std()),
              "returns": returns.tolist(), "relative_l2": float(relative.mean()), "relative_l2_std": float(relative.std())}
    (run_dir / "eval").mkdir(exist_ok=True)
    (run_dir / "eval" / f"checkpoint_step_{step:012d}.json").write_text(json.dumps(record))
    save_grid(run_dir / "eval" / f"checkpoint_step_{step:012d}.png", targets[:GRID_IMAGES], canvases[:GRID_IMAGES])
    if video is not None:
        write_video(video, targets[0], frames)
    return record


class PaintRuntime(LocalRuntime):
    """`LocalRuntime` for ``afterstate_rl/PaintGym-v0``; same loop, checkpoints and metrics."""

    def __init__(self, config: RunConfig, run_dir: str | Path, resume: bool = False) -> None:
        task = config.task
        self.images = task_images(task, config.runtime.seed)
        self.episode_steps = task.episode_steps
        self._obs_target: np.ndarray | None = None
        # reward="wgan": one discriminator rewards the env and the imagined steps; trained per update.
        self.wgan = WGANReward(resolve_device(config.runtime.device)) if task.reward == "wgan" else None
        self._last_batch: dict[str, torch.Tensor] | None = None
        super().__init__(config, run_dir, resume)
        if self.wgan is not None and self.agent.model is not None:
            self.agent.model.transition_reward = self._wgan_planes_reward

    def _wgan_planes_reward(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        return self.wgan.reward(obs[:, :3], next_obs[:, :3], obs[:, 3:6])

    def _extra_state(self) -> dict:
        return {"wgan": self.wgan.state_dict()} if self.wgan is not None else {}

    def _restore_extra(self, state: dict) -> None:
        if self.wgan is not None:
            self.wgan.load_state_dict(state["wgan"])

    def _update(self, window) -> None:
        super()._update(window)
        if self.wgan is not None:  # the discriminator learns from the canvases the batch's strokes made
            batch = self._last_batch
            for k, v in self.wgan.update(batch["next_obs"][:, :3], batch["obs"][:, 3:6]).items():
                window.losses[k] = window.losses.get(k, 0.0) + v

    def _make_envs(self) -> tuple[gym.vector.VectorEnv, gym.vector.VectorEnv]:
        task, rt = self.config.task, self.config.runtime
        return (paint_vector(task, task.num_envs, self.images.train, self.device, self.wgan),
                paint_vector(task, rt.eval_episodes, self.images.test, self.device, self.wgan))

    def _make_replay(self) -> CanvasReplay:
        return canvas_replay(self.config, self.images.train, self.env.num_envs)

    def _load_replay(self, path: Path) -> CanvasReplay:
        return CanvasReplay.load(path, self.images.train)

    def _batch(self) -> dict[str, torch.Tensor]:
        batch = planes_batch(self.replay.sample(self.config.algo.batch_size, self.rng), self.episode_steps)
        self._last_batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        return self._last_batch

    def _reset_obs(self) -> dict[str, np.ndarray]:
        seed = self.config.runtime.seed
        if self.env_step:  # resumed: new episodes, as LocalRuntime does
            seed = int(np.random.SeedSequence([seed, self.env_step]).generate_state(1)[0] % 2**31)
        obs, info = self.env.reset(seed=seed)
        self._obs_target = info["target_index"]
        return obs

    def collect_step(self, obs: dict[str, np.ndarray], episode_return: np.ndarray) -> tuple[dict, np.ndarray | None]:
        n = self.env.num_envs
        if self.env_step < self.config.runtime.warmup_steps:
            action = self.rng.uniform(-1.0, 1.0, (n, self.act_dim)).astype(np.float32)
        else:
            action = self.agent.policy.act(planes(obs, self.episode_steps))
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        if not np.isfinite(reward).all():
            raise RuntimeError(f"PaintGym returned a non-finite reward at env step {self.env_step}: {reward}")
        self.replay.add(transition_rows(obs, self._obs_target, action, next_obs, reward, terminated, truncated, info), lanes=n)
        self._obs_target = info["target_index"]
        done = terminated | truncated
        self.env_step += n
        episode_return += reward
        finished = None
        if done.any():
            finished = episode_return[done].copy()
            episode_return[done] = 0.0
        return next_obs, finished

    def _evaluate(self) -> float:
        seed = self.config.runtime.seed + EVAL_SEED_OFFSET
        returns, targets, canvases = paint_evaluate(self.agent.policy, self.eval_env, self.episode_steps, seed)
        self.last_eval = float(returns.mean())
        relative = relative_l2(targets, canvases)
        record = {"env_step": self.env_step, "mean": self.last_eval, "std": float(returns.std()), "returns": returns.tolist(),
                  "relative_l2": float(relative.mean()), "relative_l2_std": float(relative.std())}
        (self.run_dir / "eval" / f"step_{self.env_step:012d}.json").write_text(json.dumps(record))
        save_grid(self.run_dir / "eval" / f"step_{self.env_step:012d}.png", targets[:GRID_IMAGES], canvases[:GRID_IMAGES])
        return self.last_eval
