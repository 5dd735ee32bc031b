"""A run folder: config.yaml, metrics.parquet, eval/, checkpoints/ — written the same way by
both runtimes, and read back by `afterstate eval` (`evaluate_run`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from afterstate_rl.distributed.checkpoint import latest_checkpoint, load_agent_state
from afterstate_rl.distributed.config import KEY_SECTION, RAY_ONLY_KEYS, SECTIONS, ConfigError, RunConfig, read_yaml_config
from afterstate_rl.distributed.metrics import MetricsLog
from afterstate_rl.envs import Evaluation, TaskKind, recsim, task_kind
from afterstate_rl.learners import build

EVAL_SEED_OFFSET = 1_000_000  # eval episodes never share seeds with training envs


def read_stored_flat(run_dir: Path) -> dict[str, Any]:
    """The flat keys of a run folder's config.yaml, with the keys it was written before filled in
    as that run ran: a RecSim run from before `interest_update` had the masked update."""
    flat = read_yaml_config(run_dir / "config.yaml")
    if flat.get("env") == recsim.ENV_ID and "interest_update" not in flat:
        flat["interest_update"] = "category"
    return flat


def read_run_config(run_dir: Path) -> RunConfig:
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"{run_dir} is not a run folder: it has no config.yaml")
    flat = read_stored_flat(run_dir)
    if flat.get("runtime", "local") == "local":  # keys a local run never read: a folder may hold another version's defaults
        flat = {k: v for k, v in flat.items() if k not in RAY_ONLY_KEYS}
    return RunConfig.from_flat(flat)


def write_run_config(run_dir: Path, config: RunConfig) -> None:
    flat = config.to_flat()
    doc = {s: {k: v for k, v in flat.items() if KEY_SECTION.get(k, "algo") == s} for s in SECTIONS}  # an algorithm's own keys: algo
    (run_dir / "config.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))


def check_resumable(run_dir: Path, config: RunConfig, env_step: int) -> None:
    """ConfigError when a run resumed at `env_step` has nothing left to train."""
    if env_step >= config.runtime.total_steps:
        raise ConfigError(f"{run_dir} is already at env step {env_step} of total_steps={config.runtime.total_steps}: nothing to "
                          f"train. Continue it further with --resume {run_dir} --steps N, N > {env_step}")


def open_run_folder(run_dir: Path, config: RunConfig, resume_step: int | None) -> MetricsLog:
    """Prepare the run folder and write config.yaml. A resumed run (resume_step, the checkpoint's
    env step, already validated) keeps its metrics up to that step, and its config.yaml takes
    what the resume changed (`--steps`), so that a later plain `--resume` goes on from there."""
    metrics = MetricsLog(run_dir / "metrics.parquet", resume_step=resume_step)  # reads (and may refuse) before writing
    run_dir.mkdir(parents=True, exist_ok=True)
    write_run_config(run_dir, config)
    (run_dir / "eval").mkdir(exist_ok=True)
    return metrics


def checkpoint_meta(config: RunConfig, kind: TaskKind) -> dict[str, Any]:
    """What a checkpoint must match to be loaded into this run (obs_dim is an int for vector tasks,
    as run folders written before task kinds stored it)."""
    obs_dim: int | tuple[int, ...] = kind.obs_shape[0] if len(kind.obs_shape) == 1 else tuple(kind.obs_shape)
    return {"algo": config.algo.algo, "env": config.task.env, "obs_dim": obs_dim, "act_dim": kind.act_dim}


def write_evaluation(run_dir: Path, name: str, kind: TaskKind, evaluation: Evaluation, **extra: Any) -> dict[str, Any]:
    """eval/<name>.json (every episode's return, the kind's metrics, `extra`) and the kind's figure."""
    returns = evaluation.returns
    record = {**extra, "mean": float(returns.mean()), "std": float(returns.std()), "returns": returns.tolist(), **evaluation.metrics}
    (run_dir / "eval").mkdir(exist_ok=True)
    (run_dir / "eval" / f"{name}.json").write_text(json.dumps(record))
    if evaluation.figure is not None:
        kind.save_figure(run_dir / "eval" / f"{name}.png", evaluation)
    return record


def evaluate_run(run_dir: str | Path, episodes: int, seed: int | None = None, video: Path | None = None,
                 default_video: Path | None = None) -> dict[str, Any]:
    """Evaluate the latest checkpoint of a run folder: `episodes` deterministic episodes.

    Writes eval/checkpoint_step_<N>.json (and the kind's figure) and returns the record, with
    `written`: the paths of the files written. With `video` (task kinds that draw figures), an
    MP4 of the first episode step by step; `video == default_video` puts it beside the JSON.
    """
    run_dir = Path(run_dir)
    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    config = read_run_config(run_dir)
    seed = config.runtime.seed + EVAL_SEED_OFFSET if seed is None else seed
    kind = task_kind(config.task, config.runtime.seed)
    if video is not None and not kind.supports_video:
        raise ConfigError(f"--video is available for tasks that draw their episodes (afterstate_rl/PaintGym-v0), not {config.task.env}")
    env = kind.make_eval_env(episodes, seed)
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    ckpt = latest_checkpoint(run_dir, checkpoint_meta(config, kind), load_replay=None)  # evaluation needs no replay
    load_agent_state(agent, ckpt)
    reward = kind.learned_reward()
    if reward is not None and "wgan" in ckpt.runtime:
        reward.load_state_dict(ckpt.runtime["wgan"])
    frames: list | None = [] if video is not None else None
    evaluation = kind.evaluate(agent.policy.act_deterministic, env, seed, frames)
    step = int(ckpt.runtime["env_step"])
    name = f"checkpoint_step_{step:012d}"
    record = write_evaluation(run_dir, name, kind, evaluation, env_step=step, episodes=episodes, seed=seed)
    written = [run_dir / "eval" / f"{name}.json"] + ([run_dir / "eval" / f"{name}.png"] if evaluation.figure is not None else [])
    if video is not None:
        video = run_dir / "eval" / f"{name}.mp4" if video == default_video else video
        write_video(video, evaluation.figure[0][0], frames)
        written.append(video)
    return {**record, "written": ", ".join(map(str, written))}


def write_video(path: Path, target, frames: list, fps: int = 5) -> None:
    """An MP4 of one episode step by step: the target frame on the left, the episode's frames on the right."""
    import cv2

    height, width, _ = target.shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (2 * width, height))
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write the video {path}")
    for frame in frames:
        writer.write(cv2.cvtColor(np.concatenate([target, frame], 1), cv2.COLOR_RGB2BGR))
    writer.release()


def resume_seed(seed: int, env_step: int) -> int:
    """Env reset seed of a run resumed at `env_step`, for the envs a checkpoint cannot hold the
    states of (an env id registered elsewhere; the Ray runtime's env workers): they continue at
    the same step with new episodes. The run seed itself for a fresh run."""
    if not env_step:
        return seed
    return int(np.random.SeedSequence([seed, env_step]).generate_state(1)[0] % 2**31)
