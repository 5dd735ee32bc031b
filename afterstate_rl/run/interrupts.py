"""Clean interrupts: SIGINT (Ctrl-C) and SIGTERM ask a run to stop at its next safe point.

A signal handler that raised in the middle of an update or a replay insert would checkpoint a
half-updated agent or buffer, so the first SIGINT/SIGTERM only records the request; the runtime
looks at it between two phases of its loop, writes a final checkpoint and raises RunInterrupted.
A second signal stops at once (KeyboardInterrupt), for a run that does not reach a safe point.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from types import FrameType

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class RunInterrupted(Exception):
    """The run stopped on a signal after writing a final checkpoint (None if it could not)."""

    def __init__(self, signal_name: str, env_step: int, run_dir: Path, checkpoint: Path | None, reason: str = "") -> None:
        self.signal_name, self.env_step, self.run_dir, self.checkpoint = signal_name, env_step, run_dir, checkpoint
        saved = f"checkpoint {checkpoint}" if checkpoint is not None else f"no final checkpoint ({reason}); the newest earlier one is kept"
        super().__init__(f"{signal_name}: interrupted at step {env_step}; {saved}; continue with: afterstate train --resume {run_dir}")

    @property
    def exit_code(self) -> int:
        """128 + the signal number, as a shell reports a process ended by that signal."""
        return 128 + int(getattr(signal, self.signal_name))


class NonFiniteEnvError(RuntimeError):
    """The env returned a non-finite observation or reward: the run stopped with a checkpoint of
    everything before it."""


class NodeLostError(RuntimeError):
    """A node (its raylet) that held some of a run's actors died, and they did not come back: the
    run stops as on a failed write (afterstate_rl.run.loop), with a final checkpoint if it can."""


class StopRequests:
    """While entered (in the main thread), SIGINT and SIGTERM set `requested` instead of
    stopping the process; elsewhere (a run started from another thread) it does nothing."""

    def __init__(self) -> None:
        self.requested: str | None = None  # the signal's name, once one arrived
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.requested is not None:  # the second one: stop now
            self.__exit__()
            raise KeyboardInterrupt
        self.requested = signal.Signals(signum).name

    def __enter__(self) -> "StopRequests":
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
