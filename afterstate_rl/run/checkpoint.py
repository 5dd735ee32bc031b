"""Checkpoints: `checkpoints/step_<N>/` holding state.pt (agent, counters, RNG) and replay.arrow.

A checkpoint directory is written under a temporary name and renamed into place, so a crash
mid-write never leaves a half checkpoint under a real name. Loading uses
`torch.load(weights_only=True)` and checks that the checkpoint belongs to this run's algorithm
and task before anything is modified.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch

from afterstate_rl.replay.buffer import REPLAY_FILE, ReplayBuffer, ReplayError

FORMAT_VERSION = 1
STATE_FILE = "state.pt"
_STEP_DIR = re.compile(r"^step_(\d+)$")


class CheckpointError(RuntimeError):
    pass


LOW_SPACE_BYTES = 64 << 20  # a failed write with less than this left on its file system is read as a full disk


def write_torch_file(obj: Any, path: Path) -> None:
    """torch.save(obj, path), whole or not at all (a temporary file renamed into place). A failed
    write is an OSError naming `path`, its temporary file removed: torch reports a full disk as a
    RuntimeError of its stream ("basic_ios::clear: iostream error", "file write failed") that
    names neither the file nor the cause."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(obj, tmp)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    except RuntimeError as exc:
        tmp.unlink(missing_ok=True)
        if not _is_stream_failure(exc):
            raise
        raise write_failure(path, exc) from None
    os.replace(tmp, path)


def _is_stream_failure(exc: BaseException | None) -> bool:
    """Whether torch's RuntimeError (or one it was raised while handling) is its file stream failing."""
    while exc is not None:
        if isinstance(exc, RuntimeError) and any(w in str(exc) for w in ("iostream", "basic_ios", "file write failed", "unexpected pos")):
            return True
        exc = exc.__context__
    return False


def write_failure(path: Path, exc: BaseException) -> OSError:
    """An OSError for a write to `path` that failed with `exc`: ENOSPC where its file system is
    (nearly) full, else EIO, with the writer's own words."""
    try:
        full = shutil.disk_usage(path.parent).free < LOW_SPACE_BYTES
    except OSError:
        full = False
    code = errno.ENOSPC if full else errno.EIO
    while exc.__context__ is not None and _is_stream_failure(exc.__context__):  # the first failure says most
        exc = exc.__context__
    return OSError(code, f"{os.strerror(code)} ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})", str(path))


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
    writing = REPLAY_FILE
    try:  # a failed write (a full disk) leaves nothing behind: the newest whole checkpoint stays the run's last
        held = write_replay(tmp / REPLAY_FILE)
        if held is not None and held != env_step:
            env_step, runtime = held, {**runtime, "env_step": held}
        writing = STATE_FILE
        write_torch_file({"meta": {**meta, "format": FORMAT_VERSION}, "agent": agent, "runtime": runtime}, tmp / STATE_FILE)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):  # named for the checkpoint it was writing, not the temporary folder that is gone
            raise OSError(exc.errno, exc.strerror or str(exc), str(root / f"step_{env_step:012d}" / writing)) from None
        raise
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
    state_file = path / STATE_FILE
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
