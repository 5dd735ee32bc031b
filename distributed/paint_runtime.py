"""The local runtime on PaintGym: Algorithm 1 unchanged, with image observations and replay.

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
from afterstate_rl.distributed.config import RunConfig
from afterstate_rl.distributed.local import EVAL_SEED_OFFSET, LocalRuntime
from afterstate_rl.envs import TaskConfig
from afterstate_rl.envs.paint import PaintVectorEnv, load_images, observation_planes, save_grid
from afterstate_rl.learners import Policy

GRID_IMAGES = 20  # targets shown in each evaluation's PNG


def paint_vector(task: TaskConfig, num_envs: int, images: np.ndarray) -> gym.vector.VectorEnv:
    """PaintGym's batched env over `images`, taking the agents' actions in [-1, 1]."""
    env = PaintVectorEnv(num_envs, episode_steps=task.episode_steps, strokes_per_step=task.strokes_per_step, images=images)
    return gym.wrappers.vector.RescaleAction(env, np.float32(-1.0), np.float32(1.0))


def planes(obs: dict[str, np.ndarray], episode_steps: int) -> np.ndarray:
    return observation_planes(torch.from_numpy(obs["canvas"]), torch.from_numpy(obs["target"]),
                              torch.from_numpy(np.asarray(obs["step"])), episode_steps).numpy()


def paint_evaluate(policy: Policy, env: gym.vector.VectorEnv, episode_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One deterministic episode per lane on test targets 0..N−1 (cycled): (returns (N,),
    targets (N, S, S, 3), final canvases (N, S, S, 3)). A return is 1 − L_T / L_0."""
    base = env.unwrapped
    chosen = np.arange(env.num_envs) % len(base.images)
    obs, _ = env.reset(seed=seed, options={"target_index": chosen})
    returns = np.zeros(env.num_envs)
    for _ in range(episode_steps):
        obs, reward, terminated, truncated, info = env.step(policy.act(planes(obs, episode_steps), deterministic=True))
        returns += reward
    return returns, base.images[chosen], info["final_obs"]["canvas"]


class PaintRuntime(LocalRuntime):
    """`LocalRuntime` for ``afterstate_rl/PaintGym-v0``; same loop, checkpoints and metrics."""

    def __init__(self, config: RunConfig, run_dir: str | Path, resume: bool = False) -> None:
        task = config.task
        self.images = load_images(task.dataset, task.data_path, task.canvas_size, seed=config.runtime.seed, limit=task.dataset_limit)
        self.episode_steps = task.episode_steps
        self._obs_target: np.ndarray | None = None
        super().__init__(config, run_dir, resume)

    def _make_envs(self) -> tuple[gym.vector.VectorEnv, gym.vector.VectorEnv]:
        task, rt = self.config.task, self.config.runtime
        return paint_vector(task, task.num_envs, self.images.train), paint_vector(task, rt.eval_episodes, self.images.test)

    def _make_replay(self) -> CanvasReplay:
        size = self.config.task.canvas_size
        return CanvasReplay(self.config.runtime.buffer_size, (size, size, 3), self.act_dim, self.images.train,
                            episode_steps=self.episode_steps, max_lanes=max(self.env.num_envs, 1))

    def _load_replay(self, path: Path) -> CanvasReplay:
        return CanvasReplay.load(path, self.images.train)

    def _batch(self) -> dict[str, torch.Tensor]:
        s = self.replay.sample(self.config.algo.batch_size, self.rng)
        canvas, next_canvas, target = (torch.from_numpy(s[k]) for k in ("canvas", "next_canvas", "target"))
        step = torch.from_numpy(s["step"])
        return {"obs": observation_planes(canvas, target, step, self.episode_steps),
                "next_obs": observation_planes(next_canvas, target, step + 1, self.episode_steps),
                "action": torch.from_numpy(s["action"]), "reward": torch.from_numpy(s["reward"]),
                "terminated": torch.from_numpy(s["terminated"])}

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
        done = terminated | truncated
        next_canvas = np.where(done[:, None, None, None], info["final_obs"]["canvas"], next_obs["canvas"]) if done.any() else next_obs["canvas"]
        self.replay.add({"canvas": obs["canvas"], "next_canvas": next_canvas, "target_index": self._obs_target,
                         "step": np.asarray(obs["step"], np.int64), "action": action, "reward": reward.astype(np.float32),
                         "terminated": terminated.astype(np.float32)}, lanes=n)
        self._obs_target = info["target_index"]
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
        relative_l2 = 1.0 - returns
        record = {"env_step": self.env_step, "mean": self.last_eval, "std": float(returns.std()), "returns": returns.tolist(),
                  "relative_l2": float(relative_l2.mean()), "relative_l2_std": float(relative_l2.std())}
        (self.run_dir / "eval" / f"step_{self.env_step:012d}.json").write_text(json.dumps(record))
        save_grid(self.run_dir / "eval" / f"step_{self.env_step:012d}.png", targets[:GRID_IMAGES], canvases[:GRID_IMAGES])
        return self.last_eval
