"""Replay storage, runtimes, the schedule and the run configuration that composes task, algorithm and runtime."""

from afterstate_rl.distributed.checkpoint import CheckpointError
from afterstate_rl.distributed.config import ConfigError, RunConfig, RuntimeConfig
from afterstate_rl.distributed.interrupts import NonFiniteEnvError
from afterstate_rl.distributed.local import LocalRuntime
from afterstate_rl.distributed.replay import ReplayBuffer, load_replay, make_replay, transition_fields
from afterstate_rl.distributed.run_folder import evaluate_run, read_run_config
from afterstate_rl.distributed.schedule import Schedule
from afterstate_rl.distributed.trained import TrainedAgent, load

__all__ = ["CheckpointError", "ConfigError", "LocalRuntime", "NonFiniteEnvError", "ReplayBuffer", "RunConfig",
           "RuntimeConfig", "Schedule", "TrainedAgent", "evaluate_run", "load", "load_replay", "make_replay", "read_run_config", "transition_fields"]
