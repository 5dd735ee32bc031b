"""Task construction: vector envs, known termination functions, ground-truth models, and the
task kinds (envs.kinds) through which runtimes make, collect, store and evaluate a task."""

from afterstate_rl.envs.kinds import (
    KINDS,
    CanvasStorage,
    Chunk,
    Evaluation,
    NonFiniteTransitionError,
    TaskKind,
    UnknownTaskKindError,
    VectorStorage,
    task_kind,
    transition_fields,
)
from afterstate_rl.envs.paint.config import PaintConfig
from afterstate_rl.envs.recsim import RecSimParams
from afterstate_rl.envs.tasks import (
    TASK_SECTIONS,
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
    "KINDS",
    "TASKS",
    "TASK_SECTIONS",
    "PaintConfig",
    "RecSimParams",
    "CanvasStorage",
    "Chunk",
    "Evaluation",
    "NonFiniteTransitionError",
    "TaskConfig",
    "TaskKind",
    "TaskSpec",
    "UnknownTaskError",
    "UnknownTaskKindError",
    "VectorStorage",
    "make_eval_vector",
    "make_vector",
    "real_next_obs",
    "task_kind",
    "task_spec",
]
