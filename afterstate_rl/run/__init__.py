"""A run: its configuration (task + algorithm + runtime), the local runtime and the run loop both
runtimes share, the run folder (checkpoints, metrics, TensorBoard, storage) and a trained agent
read back from it."""

from afterstate_rl.run.checkpoint import CheckpointError
from afterstate_rl.run.config import ConfigError, RayConfig, RunConfig, RuntimeConfig
from afterstate_rl.run.folder import evaluate_run, read_run_config
from afterstate_rl.run.interrupts import NonFiniteEnvError
from afterstate_rl.run.local import LocalRuntime
from afterstate_rl.run.schedule import Schedule
from afterstate_rl.run.trained import TrainedAgent, load

__all__ = ["CheckpointError", "ConfigError", "LocalRuntime", "NonFiniteEnvError", "RayConfig", "RunConfig", "RuntimeConfig", "Schedule",
           "TrainedAgent", "evaluate_run", "load", "read_run_config"]
