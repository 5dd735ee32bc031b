"""Task construction: vector envs, known termination functions, ground-truth models."""

from afterstate_rl.envs.tasks import (
    TASKS,
    TaskConfig,
    TaskSpec,
    UnknownTaskError,
    make_eval_vector,
    make_vector,
    real_next_obs,
    task_spec,
)

__all__ = [
    "TASKS",
    "TaskConfig",
    "TaskSpec",
    "UnknownTaskError",
    "make_eval_vector",
    "make_vector",
    "real_next_obs",
    "task_spec",
]
