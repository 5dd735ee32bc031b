"""The run loop both runtimes share: the progress bar, stop requests (a signal ends the run at
its next safe point with a final checkpoint), the schedule's evaluations, metrics rows and
checkpoints, the end of the run, and what is released after it (metrics, the folder's lock).

A runtime supplies only how a run moves on (`Phases`): one phase of env steps and updates in one
process (LocalRuntime), or one poll of the Ray actors that move it on their own (RayRuntime).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Protocol

from tqdm import tqdm

from afterstate_rl.run.checkpoint import list_checkpoints
from afterstate_rl.run.interrupts import NodeLostError, RunInterrupted, StopRequests
from afterstate_rl.run.storage import StorageError

POSTFIX_EVERY_S = 1.0  # progress-bar statistics at most this often


class Phases(Protocol):
    """What a runtime gives the loop. `env_step`, `schedule`, `metrics`, `lock`, `config`,
    `run_dir` and `last_eval` are the runtime's own; `bar` is set by the loop before `start`."""

    env_step: int
    last_eval: float | None
    bar: tqdm

    def start(self) -> None: ...  # before the first phase (the Ray runtime's actors)
    def advance(self) -> bool: ...  # one phase; False when nothing new is known yet (poll again)
    def checkpoint_states(self) -> Any: ...  # what one step's evaluation and checkpoint share (the Ray learners' states), or None
    def evaluate(self, states: Any) -> float: ...  # an evaluation at env_step, written to eval/
    def log(self, evaluated: bool) -> dict[str, Any]: ...  # one metrics row, appended and flushed
    def save(self, states: Any = None) -> Path: ...  # a checkpoint at env_step
    def stop(self, failed: bool) -> None: ...  # after the loop, however it ended (the Ray actors)


def _push(runtime: Any) -> None:
    """Mirror the run folder to its store (`runtime.run_store`, afterstate_rl.run.storage), if it has one.
    A store that fails stops the run here, right after a checkpoint: StorageError says where the
    local copy is and how to go on."""
    store = getattr(runtime, "run_store", None)
    if store is None:
        return
    try:
        store.push()
    except StorageError as exc:
        newest = list_checkpoints(runtime.run_dir)[-1:]
        raise StorageError(f"{exc}. The run stopped at env step {runtime.env_step}; its local copy {runtime.run_dir} holds "
                           f"everything written so far (newest checkpoint {newest[0].name if newest else 'none'}, and the "
                           f"replay's log): continue with --resume {store.uri} once the store answers (the newer local copy "
                           f"is used and pushed), or with --resume {runtime.run_dir} here") from None


class RunStoppedError(Exception):
    """The run stopped on a failure of its environment: a write it needs (a full disk, a read-only
    or vanished folder), or a lost node (distributed.resources.NodeLostError). The message says
    what failed, what survived (a final checkpoint if one could still be written) and how to go on."""


def run_loop(runtime: Any) -> dict[str, Any]:
    """Run `runtime` (a `Phases`) to its total_steps; its last metrics row. With a run store,
    the folder is pushed to it after the start, after every checkpoint and at the end. A failed
    write or a lost node stops the run with RunStoppedError, after a final checkpoint where one
    can still be written."""
    rt = runtime.config.runtime
    bar = runtime.bar = tqdm(total=rt.total_steps, initial=runtime.env_step, unit="step", disable=not rt.progress, dynamic_ncols=True)
    started, failed, finished, last_postfix = False, True, False, 0.0
    stopped_by: Exception | None = None
    final: tuple[Path | None, str] | None = None  # the final checkpoint after a failure: (its path, or None and why not)
    saving = False
    with StopRequests() as stop:
        try:
            runtime.start()
            started = True
            _push(runtime)
            while True:
                if stop.requested:  # between two phases: the agent and replay are whole
                    raise RunInterrupted(stop.requested, runtime.env_step, runtime.run_dir, runtime.save())
                if not runtime.advance():
                    continue
                bar.update(min(runtime.env_step, rt.total_steps) - bar.n)  # a last phase may pass the total: the bar ends at it
                due = runtime.schedule.tick(runtime.env_step)
                states = runtime.checkpoint_states() if due.checkpoint else None
                if due.evaluate:
                    value = runtime.evaluate(states)
                    bar.write(f"step {runtime.env_step}: eval return {value:.1f} over {rt.eval_episodes} episodes")
                if due.log:
                    runtime.log(due.evaluate)
                if due.checkpoint:
                    saving = True  # if it fails, the newest whole checkpoint is the one before: no second try
                    runtime.save(states)
                    saving, finished = False, due.finished
                    _push(runtime)
                if rt.progress and runtime.metrics.rows and time.perf_counter() - last_postfix > POSTFIX_EVERY_S:
                    bar.set_postfix(_postfix(runtime.metrics.rows[-1], runtime.last_eval), refresh=False)
                    last_postfix = time.perf_counter()
                if due.finished:
                    break
            failed = False
        except RunInterrupted:
            failed = False  # a clean stop: whatever the runtime started stops gracefully
            raise
        except (StorageError, TimeoutError, ConnectionError):  # the store's own message; Ray's time-outs are not writes
            raise
        except (OSError, NodeLostError) as exc:  # a final checkpoint while the actors still run, if one can be written
            stopped_by, final = exc, _final_checkpoint(runtime, started and not saving)
        finally:
            if started:
                runtime.stop(failed)
            bar.close()
            try:
                runtime.metrics.close()
                if started and not failed:  # a failed run's newest checkpoint was pushed when it was written
                    _push(runtime)  # the last rows and the final (or interrupted run's) checkpoint
            except StorageError:
                if stopped_by is None:
                    raise
            except OSError as exc:
                if stopped_by is None:  # the run itself went well: only what is written after its end failed
                    stopped_by = exc
            finally:
                runtime.lock.release()
                if stopped_by is not None:
                    remove_partial_writes(runtime.run_dir)
    if stopped_by is not None:
        raise RunStoppedError(_stopped_message(runtime, stopped_by, final, finished and final is None)) from None
    return runtime.metrics.rows[-1] if runtime.metrics.rows else {}


def _final_checkpoint(runtime: Any, attempt: bool) -> tuple[Path | None, str] | None:
    """A checkpoint at the current step after a failed write elsewhere: (its path, ""), or (None,
    why it could not be written); None when none was attempted."""
    if not attempt:
        return None
    try:
        return runtime.save(), ""
    except Exception as exc:  # the disk is still full, or an actor went with it
        return None, exc.strerror if isinstance(exc, OSError) and exc.strerror else f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"


def _stopped_message(runtime: Any, exc: Exception, final: tuple[Path | None, str] | None, finished: bool) -> str:
    if isinstance(exc, OSError):
        what, fix = f"{exc.filename or runtime.run_dir}: {exc.strerror or exc}", "free space (or fix the folder)"
    else:
        what, fix = str(exc), "once the cluster has the nodes again,"
    newest = list_checkpoints(runtime.run_dir)[-1:]
    if finished:
        return (f"{what}; the run had finished: its final checkpoint {newest[0]} is whole (nothing to resume; "
                f"afterstate eval {runtime.run_dir} reads it), only what is written after it failed")
    if final is not None and final[0] is not None:
        kept = f"its final checkpoint {final[0]} was written"
    else:
        kept = (f"no final checkpoint could be written ({final[1]}); " if final else "") + (
            f"the newest whole checkpoint is {newest[0]}" if newest else "no checkpoint was written")
    return f"{what}; the run stopped at env step {runtime.env_step}; {kept}; {fix} continue with: afterstate train --resume {runtime.run_dir}"


def remove_partial_writes(run_dir: Path) -> None:
    """The temporary files (`*.tmp`) of writes that failed part-way: each is renamed into place
    only when whole, so none holds anything a resume needs (a checkpoint's own temporary folder
    is removed by save_checkpoint when its write fails)."""
    for path in Path(run_dir).rglob("*.tmp"):
        if path.is_file():
            path.unlink(missing_ok=True)


def _postfix(row: dict[str, Any], last_eval: float | None) -> dict[str, str]:
    return {"sps": f"{row['env_steps_per_s']:.0f}", "ups": f"{row['updates_per_s']:.0f}",
            "eval": "-" if last_eval is None else f"{last_eval:.1f}",
            **{k: f"{row[k]:.3g}" for k in ("critic_loss", "actor_loss", "dynamics_loss") if row.get(k) is not None}}
