"""One schedule for evaluation, logging and checkpoints, used by both runtimes."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Due:
    evaluate: bool
    log: bool
    checkpoint: bool
    finished: bool


@dataclass
class Schedule:
    """Every `*_interval` env steps (and at the end of the run): evaluate, log, checkpoint.

    `tick(env_step)` says what is due at this env step and moves each due event to its next
    multiple past `env_step`; logging is also due whenever an evaluation is (the row holds it).
    `state_dict()` is what a checkpoint keeps (the next step of each event).
    """

    total_steps: int
    eval_interval: int
    log_interval: int
    checkpoint_interval: int
    next_eval: int = 0
    next_log: int = 0
    next_checkpoint: int = 0

    def __post_init__(self) -> None:
        self.next_eval = self.next_eval or self.eval_interval
        self.next_log = self.next_log or self.log_interval
        self.next_checkpoint = self.next_checkpoint or self.checkpoint_interval

    @classmethod
    def of(cls, runtime) -> "Schedule":
        """The schedule a RuntimeConfig describes."""
        return cls(runtime.total_steps, runtime.eval_interval, runtime.log_interval, runtime.checkpoint_interval)

    @staticmethod
    def _after(next_step: int, interval: int, env_step: int) -> int:
        while next_step <= env_step:
            next_step += interval
        return next_step

    def tick(self, env_step: int) -> Due:
        finished = env_step >= self.total_steps
        evaluate = env_step >= self.next_eval or finished
        log = env_step >= self.next_log or evaluate
        checkpoint = env_step >= self.next_checkpoint or finished
        if evaluate:
            self.next_eval = self._after(self.next_eval, self.eval_interval, env_step)
        if log:
            self.next_log = self._after(self.next_log, self.log_interval, env_step)
        if checkpoint:
            self.next_checkpoint = self._after(self.next_checkpoint, self.checkpoint_interval, env_step)
        return Due(evaluate, log, checkpoint, finished)

    def state_dict(self) -> dict[str, int]:
        return {"next_eval": self.next_eval, "next_log": self.next_log, "next_checkpoint": self.next_checkpoint}

    def load_state_dict(self, state: dict) -> None:
        self.next_eval, self.next_log, self.next_checkpoint = int(state["next_eval"]), int(state["next_log"]), int(state["next_checkpoint"])
