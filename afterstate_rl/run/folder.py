"""A run folder: config.yaml, metrics.parquet, eval/, checkpoints/ — written the same way by
both runtimes, and read back by `afterstate eval` (`evaluate_run`)."""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from afterstate_rl.envs import Evaluation, TaskKind, recsim, task_kind
from afterstate_rl.learners import AlgoConfig, build
from afterstate_rl.run.checkpoint import latest_checkpoint, load_agent_state
from afterstate_rl.run.config import (
    RAY_ONLY_KEYS,
    ConfigError,
    RunConfig,
    read_yaml_config,
)
from afterstate_rl.run.metrics import MetricsLog

EVAL_SEED_OFFSET = 1_000_000  # eval episodes never share seeds with training envs


def read_stored_flat(run_dir: Path) -> dict[str, Any]:
    """The flat keys of a run folder's config.yaml, with the keys it was written before filled in
    as that run ran (a RecSim run from before `interest_update` had the masked update) and the
    retired ones translated (`samples_per_insert`: null was updates_per_step × batch_size, 0 the
    limiter off, a number that many sampled transitions per inserted one)."""
    flat = read_yaml_config(run_dir / "config.yaml")
    if flat.get("env") == recsim.ENV_ID and "interest_update" not in flat:
        flat["interest_update"] = "category"
    if "samples_per_insert" in flat:
        spi = flat.pop("samples_per_insert")
        if spi is not None and float(spi) == 0:
            flat["rate_limiter"] = False
        elif spi is not None:
            flat["updates_per_step"] = float(spi) / int(flat.get("batch_size", AlgoConfig.batch_size))
    return flat


LOCK_FILE = ".lock"  # in the run folder: {"pid", "host", "started"} of the driver training it


class RunFolderInUseError(ConfigError):
    """The run folder is held by another live driver."""


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


class RunLock:
    """One driver per run folder: `acquire` creates `<run_dir>/.lock` (pid, host, start time)
    exclusively, or refuses with RunFolderInUseError naming the live holder; a lock left by a
    process of this host that is gone is taken over, with a note. Held by this process already,
    it is shared (the CLI takes it before it clears a folder, then the runtime). `release`
    removes it, and the folder too if acquiring made it and it is still empty."""

    def __init__(self, path: Path, made_folder: bool) -> None:
        self.path, self.made_folder = path, made_folder

    @staticmethod
    def _me() -> dict[str, Any]:
        return {"pid": os.getpid(), "host": socket.gethostname()}

    @classmethod
    def _live_other(cls, holder: dict) -> bool:
        """Held by a driver other than this process that may still run (any on another host)."""
        me = cls._me()
        if holder.get("pid") == me["pid"] and holder.get("host") == me["host"]:
            return False
        return holder.get("host") not in (me["host"], None) or _pid_alive(int(holder.get("pid", -1)))

    @staticmethod
    def _in_use(run_dir: Path, path: Path, holder: dict) -> RunFolderInUseError:
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(holder.get("started", 0)))
        return RunFolderInUseError(f"run folder {run_dir} is in use by pid {holder.get('pid')} on host {holder.get('host')} "
                                   f"(since {since}); wait for that run to end or stop it, or choose another --run-dir. "
                                   f"A lock whose driver is gone on another host can be removed: rm {path}")

    @classmethod
    def check(cls, run_dir: Path) -> None:
        """RunFolderInUseError if a live driver other than this process holds `run_dir`."""
        path = Path(run_dir) / LOCK_FILE
        holder = _read_lock(path)
        if holder is not None and cls._live_other(holder):
            raise cls._in_use(Path(run_dir), path, holder)

    @classmethod
    def acquire(cls, run_dir: Path) -> "RunLock":
        run_dir = Path(run_dir)
        made = not run_dir.exists()
        run_dir.mkdir(parents=True, exist_ok=True)
        path = run_dir / LOCK_FILE
        for attempt in range(50):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = _read_lock(path)
                if holder is None and attempt < 20:  # being written this instant: look again shortly
                    time.sleep(0.05)
                    continue
                holder = holder or {}
                if cls._live_other(holder):
                    raise cls._in_use(run_dir, path, holder) from None
                if holder.get("pid") != os.getpid():
                    print(f"afterstate: note: run folder {run_dir} was locked by pid {holder.get('pid')}, which is no longer "
                          "running; taking it over", file=sys.stderr)
                    path.unlink(missing_ok=True)
                    continue
                return cls(path, made)  # this process holds it already
            with os.fdopen(fd, "w") as f:
                json.dump({**cls._me(), "started": time.time()}, f)
            return cls(path, made)
        raise RunFolderInUseError(f"run folder {run_dir}: its lock {path} keeps changing hands; is another driver starting on it?")

    def release(self) -> None:
        holder = _read_lock(self.path)
        if holder is not None and not self._live_other(holder) and holder.get("pid") == os.getpid():
            self.path.unlink(missing_ok=True)
        if self.made_folder:
            try:
                self.path.parent.rmdir()  # only if still empty: nothing was written
            except OSError:
                pass


def _read_lock(path: Path) -> dict | None:
    try:
        holder = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return holder if isinstance(holder, dict) else None


def read_run_config(run_dir: Path) -> RunConfig:
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"{run_dir} is not a run folder: it has no config.yaml")
    flat = read_stored_flat(run_dir)
    if flat.get("runtime", "local") == "local":  # keys a local run never read: a folder may hold another version's defaults
        flat = {k: v for k, v in flat.items() if k not in RAY_ONLY_KEYS}
    return RunConfig.from_flat(flat)


def write_run_config(run_dir: Path, config: RunConfig) -> None:
    """config.yaml: the sections the run reads (a section it does not read holds its defaults,
    which is all it may hold), each key with its value."""
    doc = {name: config.section_flat(name) for name in config.sections_read()}
    (run_dir / "config.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))


def check_resumable(run_dir: Path, config: RunConfig, env_step: int) -> None:
    """ConfigError when a run resumed at `env_step` has nothing left to train."""
    if env_step >= config.runtime.total_steps:
        raise ConfigError(f"{run_dir} is already at env step {env_step} of total_steps={config.runtime.total_steps}: nothing to "
                          f"train. Continue it further with --resume {run_dir} --steps N, N > {env_step}")


def open_run_folder(run_dir: Path, config: RunConfig, resume_step: int | None) -> tuple["RunLock", MetricsLog]:
    """Take the folder's lock, then prepare it and write config.yaml; the lock is released again
    if that fails. A resumed run (resume_step, the checkpoint's env step, already validated)
    keeps its metrics up to that step, and its config.yaml takes what the resume changed
    (`--steps`), so that a later plain `--resume` goes on from there."""
    lock = RunLock.acquire(run_dir)  # before anything is written to it
    try:
        metrics = MetricsLog(run_dir / "metrics.parquet", resume_step=resume_step)  # reads (and may refuse) before writing
        write_run_config(run_dir, config)
        (run_dir / "eval").mkdir(exist_ok=True)
    except BaseException:
        lock.release()
        raise
    return lock, metrics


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
                 default_video: Path | None = None, on_result: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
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
    if on_result is not None:  # before any file is written: a folder that cannot be written still gives its result
        returns = evaluation.returns
        on_result({"env_step": step, "episodes": episodes, "seed": seed, "mean": float(returns.mean()), "std": float(returns.std())})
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
