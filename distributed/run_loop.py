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

from afterstate_rl.distributed.interrupts import RunInterrupted, StopRequests
from afterstate_rl.distributed.checkpoint import list_checkpoints
from afterstate_rl.distributed.storage import StorageError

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
    """Mirror the run folder to its store (`runtime.run_store`, distributed.storage), if it has one.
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


def run_loop(runtime: Any) -> dict[str, Any]:
    """Run `runtime` (a `Phases`) to its total_steps; its last metrics row. With a run store,
    the folder is pushed to it after the start, after every checkpoint and at the end."""
    rt = runtime.config.runtime
    bar = runtime.bar = tqdm(total=rt.total_steps, initial=runtime.env_step, unit="step", disable=not rt.progress, dynamic_ncols=True)
    started, failed, last_postfix = False, True, 0.0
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
                    runtime.save(states)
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
        finally:
            if started:
                runtime.stop(failed)
            bar.close()
            runtime.metrics.close()
            try:
                if started and not failed:  # a failed run's newest checkpoint was pushed when it was written
                    _push(runtime)  # the last rows and the final (or interrupted run's) checkpoint
            finally:
                runtime.lock.release()
    return runtime.metrics.rows[-1] if runtime.metrics.rows else {}


def _postfix(row: dict[str, Any], last_eval: float | None) -> dict[str, str]:
    return {"sps": f"{row['env_steps_per_s']:.0f}", "ups": f"{row['updates_per_s']:.0f}",
            "eval": "-" if last_eval is None else f"{last_eval:.1f}",
            **{k: f"{row[k]:.3g}" for k in ("critic_loss", "actor_loss", "dynamics_loss") if row.get(k) is not None}}
