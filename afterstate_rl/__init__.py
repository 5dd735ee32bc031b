"""afterstate-rl: model-based afterstate actor-critic agents, from one process to a Ray cluster.

Q(s, a) = f_rew(s, a) + γ·V(s, f_trans(s, a)), with the models learned on replay while the agent
learns. The public API re-exports the pieces a user composes.
"""

from afterstate_rl.distributed import (
    CheckpointError,
    ConfigError,
    LocalRuntime,
    NonFiniteEnvError,
    ReplayBuffer,
    RunConfig,
    RuntimeConfig,
    evaluate,
)
from afterstate_rl.envs import TASKS, TaskConfig, make_vector
from afterstate_rl.learners import ALGOS, Agent, AlgoConfig, build

__version__ = "0.1.0"

__all__ = [
    "ALGOS", "TASKS", "Agent", "AlgoConfig", "CheckpointError", "ConfigError", "LocalRuntime",
    "NonFiniteEnvError", "ReplayBuffer", "RunConfig", "RuntimeConfig", "TaskConfig", "build", "evaluate", "make_vector",
]
