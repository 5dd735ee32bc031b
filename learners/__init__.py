"""Networks, world models and the update rules of every algorithm."""

from afterstate_rl.learners.agent import Agent, Batch, Policy
from afterstate_rl.learners.config import ALGOS, AlgoConfig


def build(config: AlgoConfig, obs_dim: int, act_dim: int, task_id: str) -> Agent:
    """The agent `config` describes, for a task with these (flat) observation and action sizes."""
    from afterstate_rl.envs import task_spec

    return Agent(config, obs_dim, act_dim, task_spec(task_id))


__all__ = ["ALGOS", "Agent", "AlgoConfig", "Batch", "Policy", "build"]
