"""Replay storage, runtimes and the run configuration that composes task, algorithm and runtime."""

from afterstate_rl.distributed.checkpoint import CheckpointError
from afterstate_rl.distributed.config import ConfigError, RunConfig, RuntimeConfig
from afterstate_rl.distributed.local import LocalRuntime, NonFiniteEnvError, evaluate, read_run_config
from afterstate_rl.distributed.replay import ReplayBuffer, transition_fields

__all__ = ["CheckpointError", "ConfigError", "LocalRuntime", "NonFiniteEnvError", "ReplayBuffer", "RunConfig",
           "RuntimeConfig", "evaluate", "read_run_config", "transition_fields"]
