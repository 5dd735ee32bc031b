"""afterstate-rl: model-based afterstate actor-critic agents, from one process to a Ray cluster.

Q(s, a) = f_rew(s, a) + γ·V(s, f_trans(s, a)), with the models learned on replay while the agent
learns. The public API re-exports the pieces a user composes.
"""

from afterstate_rl.envs import TASKS, Chunk, PaintConfig, RecSimParams, TaskConfig, make_vector, task_kind
from afterstate_rl.learners import ALGOS, Agent, AlgoConfig, Batch, ModelLearner, PolicyLearner, build
from afterstate_rl.replay import ReplayBuffer, make_replay
from afterstate_rl.run import (
    CheckpointError,
    ConfigError,
    LocalRuntime,
    NonFiniteEnvError,
    RayConfig,
    RunConfig,
    RuntimeConfig,
    Schedule,
    TrainedAgent,
    evaluate_run,
    load,
)

__version__ = "0.1.0"

__all__ = [
    "ALGOS", "TASKS", "Agent", "AlgoConfig", "Batch", "CheckpointError", "Chunk", "ConfigError", "LocalRuntime",
    "ModelLearner", "NonFiniteEnvError", "PaintConfig", "PolicyLearner", "RayConfig", "RecSimParams", "ReplayBuffer", "RunConfig",
    "RuntimeConfig", "Schedule",
    "TaskConfig", "TrainedAgent", "build", "evaluate_run", "load", "make_replay", "make_vector", "task_kind",
]
