"""Checkpoints: `checkpoints/step_<N>/` holding state.pt (agent, counters, RNG) and replay.arrow.

A checkpoint directory is written under a temporary name and renamed into place, so a crash
mid-write never leaves a half checkpoint under a real name. Loading uses
`torch.load(weights_only=True)` and checks that the checkpoint belongs to this run's algorithm
and task before anything is modified.
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch

from afterstate_rl.distributed.replay import REPLAY_FILE, ReplayBuffer, ReplayError

FORMAT_VERSION = 1
_STEP_DIR = re.compile(r"^step_(\d+)$")


class CheckpointError(RuntimeError):
    pass


@dataclass
class Checkpoint:
    meta: dict[str, Any]  # format, algo, env, obs_dim, act_dim
    agent: dict[str, Any]
    runtime: dict[str, Any]  # env_step, counters, RNG states
    replay: Any  # what `load_replay` returned: a ReplayBuffer, or a CanvasReplay for PaintGym
    path: Path


def list_checkpoints(run_dir: Path) -> list[Path]:
    root = run_dir / "checkpoints"
    if not root.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in root.iterdir() if (m := _STEP_DIR.match(p.name)) and p.is_dir()]
    return [p for _, p in sorted(found)]


def save_checkpoint(run_dir: Path, env_step: int, meta: dict, agent: dict, runtime: dict,
                    write_replay: Callable[[Path], int | None], keep: int) -> Path:
    """`write_replay(path)` writes the replay snapshot (ReplayBuffer.save, or the replay actor's
    bytes) and may return the transitions ever inserted that it holds: where that differs from
    `env_step` (the Ray runtime's env workers go on while it saves), the checkpoint's name and
    runtime env step are the snapshot's, so name, counters and replay agree. Leftovers of a save
    that was interrupted (one driver holds the folder: run_folder.RunLock) are removed first."""
    root = run_dir / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    for left in root.glob(".tmp_step_*"):
        shutil.rmtree(left, ignore_errors=True)
    tmp = root / f".tmp_step_{env_step:012d}"
    tmp.mkdir()
    held = write_replay(tmp / REPLAY_FILE)
    if held is not None and held != env_step:
        env_step, runtime = held, {**runtime, "env_step": held}
    torch.save({"meta": {**meta, "format": FORMAT_VERSION}, "agent": agent, "runtime": runtime}, tmp / "state.pt")
    final = root / f"step_{env_step:012d}"
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    for old in list_checkpoints(run_dir)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def load_checkpoint(path: Path, expect: dict[str, Any], load_replay: Callable[[Path], Any] | None = ReplayBuffer.load) -> Checkpoint:
    """Read and validate a checkpoint directory. `expect`: meta entries that must match;
    `load_replay(path)` reads the replay snapshot (raising ReplayError when it is bad); None
    leaves the replay unread (`Checkpoint.replay` is None), for callers that only need weights."""
    state_file = path / "state.pt"
    try:
        state = torch.load(state_file, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} has no state.pt") from None
    except Exception as exc:  # truncated or foreign file: torch raises several types
        raise CheckpointError(f"checkpoint {state_file} is corrupt or not a checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict) or not {"meta", "agent", "runtime"} <= set(state):
        raise CheckpointError(f"checkpoint {state_file} is not an afterstate-rl checkpoint")
    meta = state["meta"]
    if meta.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {state_file} has format {meta.get('format')}, this version reads {FORMAT_VERSION}")
    for key, value in expect.items():
        if meta.get(key) != value:
            raise CheckpointError(f"checkpoint {path} was written for {key}={meta.get(key)!r}, this run has {key}={value!r}")
    if load_replay is None:
        return Checkpoint(meta, state["agent"], state["runtime"], None, path)
    try:
        replay = load_replay(path / REPLAY_FILE)
    except ReplayError as exc:
        raise CheckpointError(str(exc)) from exc
    return Checkpoint(meta, state["agent"], state["runtime"], replay, path)


def load_agent_state(agent: Any, ckpt: Checkpoint) -> None:
    """Load the checkpoint's agent state into `agent`, or CheckpointError if it does not fit."""
    try:
        agent.load_state_dict(ckpt.agent)
    except (RuntimeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"checkpoint {ckpt.path} does not fit this agent: {exc}") from exc


def latest_checkpoint(run_dir: Path, expect: dict[str, Any], load_replay: Callable[[Path], Any] | None = ReplayBuffer.load) -> Checkpoint:
    """The newest checkpoint of `run_dir`. When it is corrupt, the error names the newest older
    one that loads, and how to continue from it (nothing is moved or deleted here)."""
    found = list_checkpoints(run_dir)
    if not found:
        raise CheckpointError(f"{run_dir} holds no checkpoint (looked for {run_dir / 'checkpoints' / 'step_<N>'})")
    try:
        return load_checkpoint(found[-1], expect, load_replay)
    except CheckpointError as newest_error:
        for older in reversed(found[:-1]):
            try:
                load_checkpoint(older, expect, load_replay)
            except CheckpointError:
                continue
            aside = found[-1].with_name(f"corrupt_{found[-1].name}")
            raise CheckpointError(f"{newest_error}. The previous checkpoint {older} is intact: move the bad one aside "
                                  f"(mv {found[-1]} {aside}) and run the same command again to continue from "
                                  f"{older.name}") from None
        raise
