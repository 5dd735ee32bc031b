"""Networks, world models and the update rules of every algorithm."""

from afterstate_rl.learners.agent import Agent, Batch, Policy
from afterstate_rl.learners.config import ALGOS, AlgoConfig


def build(config: AlgoConfig, obs_dim: int | tuple[int, ...], act_dim: int, task: "str | TaskSpec", device: str = "cpu") -> Agent:
    """The agent `config` describes, for a task (its id, or its TaskSpec with options applied:
    `TaskConfig.spec()`) with this observation size (or (C, H, W) image shape) and action size,
    its networks on `device`."""
    from afterstate_rl.envs import TaskSpec, task_spec

    return Agent(config, obs_dim, act_dim, task if isinstance(task, TaskSpec) else task_spec(task), device)


__all__ = ["ALGOS", "Agent", "AlgoConfig", "Batch", "Policy", "build"]
