"""An agent = a policy learner, and for learned-model afterstate agents a model learner, sharing
one world model; and the factories that build each learner from its config.

The local runtime drives `Agent.update` (Algorithm 1: one model step, then one policy step on
the same batch); the Ray runtime builds each learner on its own (`make_model_learner`,
`make_policy_learner`) inside its actor. `Agent.state_dict()` merges both learners' states into
one flat dict, the checkpoint layout of every run folder.
"""

from __future__ import annotations

import torch
from torch import nn

from afterstate_rl.envs import TaskSpec, task_spec
from afterstate_rl.learners.batch import Batch
from afterstate_rl.learners.candidate_learner import CandidateLearner, CandidatePolicy, make_candidate_model, make_candidate_policy
from afterstate_rl.learners.config import AlgoConfig
from afterstate_rl.learners.agent_state import merge_states, split_state
from afterstate_rl.learners.mbpo import MBPOAgent, make_ensemble
from afterstate_rl.learners.model_learner import ModelLearner
from afterstate_rl.learners.networks import ObsShape, obs_shape
from afterstate_rl.learners.policy_learner import Metrics, Policy, PolicyLearner
from afterstate_rl.learners.world_model import GroundTruthModel, WorldModel


def make_model(config: AlgoConfig, shape: ObsShape, act_dim: int, task: TaskSpec) -> nn.Module | None:
    """The world model afterstate agents imagine with: learned (WorldModel; the cVAE for image
    observations) or ground truth (the task's exact functions); None for plain baselines."""
    if not config.afterstate:
        return None
    if config.mbpo:  # mbpo-as: the Gaussian ensemble's elite mean
        return make_ensemble(config, shape[0], act_dim)
    if config.discrete and config.models == "learned":
        return make_candidate_model(config, shape, task)
    if config.models == "ground-truth":
        if task.gt_dynamics is None or task.gt_reward is None:
            raise ValueError(f"models='ground-truth' needs exact models; task {task.task_id} has none (only Pendulum-v1 and PaintGym do)")
        return GroundTruthModel(task.gt_dynamics, task.gt_reward, task.gt_transition_reward)
    if len(shape) == 3:
        from afterstate_rl.learners.paint_model import PaintWorldModel, PaperPaintWorldModel

        if config.critic_input in ("state-latent", "latent"):
            raise ValueError(f"critic_input={config.critic_input!r} is not available for image observations: "
                             "the cVAE's latent is inferred from the next canvas, which imagination does not have")
        reward_net = None
        if config.reward_model == "learned":
            from afterstate_rl.learners.conv_networks import ConvEnsembleCritic

            reward_net = ConvEnsembleCritic(1, shape[0], shape[1], act_dim, config.hidden_sizes, config.encoder)
        if config.model_maps == "mlp":
            return PaperPaintWorldModel(shape, act_dim, task.episode_steps, config.model_latent, transition_reward=task.gt_transition_reward,
                                        reward_net=reward_net, objective=config.model_objective)
        return PaintWorldModel(shape, act_dim, task.episode_steps, config.model_latent, transition_reward=task.gt_transition_reward,
                               maps_at=config.model_maps, reward_net=reward_net, objective=config.model_objective)
    return WorldModel(shape[0], act_dim, config.model_hidden, config.model_latent, termination=config.imagined_termination == "learned",
                      target=config.dynamics_target)


def _place(module: nn.Module | None, shape: ObsShape, device: torch.device) -> nn.Module | None:
    if module is not None:
        module.to(device)
        if len(shape) == 3:  # oneDNN convolutions run ~1.3x faster on channels-last weights (PaintGym 64x64 update)
            module.to(memory_format=torch.channels_last)
    return module


def make_model_learner(config: AlgoConfig, obs_dim: int | ObsShape, act_dim: int, task: TaskSpec,
                       device: str | torch.device = "cpu", model: nn.Module | None = None) -> ModelLearner | None:
    """The model learner of a learned-model afterstate agent; None for plain and GT agents."""
    if not config.learned_models:
        return None
    shape, device = obs_shape(obs_dim), torch.device(device)
    model = model if model is not None else _place(make_model(config, shape, act_dim, task), shape, device)
    return ModelLearner(model, config.model_lr, device, config.fp32_precision)


def make_policy(config: AlgoConfig, obs_dim: int | ObsShape, act_dim: int, task: TaskSpec,
                device: str | torch.device = "cpu") -> Policy | CandidatePolicy:
    """An acting copy of the algorithm's policy (env workers, evaluation), which loads the policy
    learner's published weights: the actor, or for the DQN family the candidate scorer."""
    if config.discrete:
        return make_candidate_policy(config, obs_shape(obs_dim), task, device)
    return Policy(config, obs_dim, act_dim, device)


def make_policy_learner(config: AlgoConfig, obs_dim: int | ObsShape, act_dim: int, task: TaskSpec,
                        device: str | torch.device = "cpu", model: nn.Module | None = None) -> PolicyLearner | CandidateLearner:
    """The policy learner (for the DQN family, the value learner); `model` shares a model
    learner's module (one process), else it builds its own copy, which a learned agent
    refreshes with `load_model`."""
    shape, device = obs_shape(obs_dim), torch.device(device)
    if model is None:
        model = _place(make_model(config, shape, act_dim, task), shape, device)
    if config.discrete:
        return CandidateLearner(config, shape, task, model, device)
    learner = PolicyLearner(config, shape, act_dim, task, model, device)
    if len(shape) == 3:
        for module in learner.modules().values():
            module.to(memory_format=torch.channels_last)
    return learner


class Agent:
    """The learners of one algorithm (sac, td3, ddpg, dqn and their as- forms), in one process."""

    def __init__(self, policy_learner: PolicyLearner | CandidateLearner, model_learner: ModelLearner | None = None) -> None:
        self.policy_learner, self.model_learner = policy_learner, model_learner
        self.policy: Policy | CandidatePolicy = policy_learner.policy

    def after_collect(self, replay: object, env_step: int) -> Metrics:
        """The runtime's hook after each collect past the warm-up: nothing for these agents (MBPO
        fits its model and rolls out here, learners.mbpo)."""
        return {}

    def update(self, batch: Batch) -> Metrics:
        """Algorithm 1's update step: the world model, then the critic (and actor) on one batch."""
        metrics = self.model_learner.update(batch) if self.model_learner is not None else {}
        metrics.update(self.policy_learner.update(batch))
        return metrics

    @property
    def policy_updates(self) -> int:
        return self.policy_learner.updates

    @property
    def model_updates(self) -> int:
        return self.model_learner.updates if self.model_learner is not None else 0

    def state_dict(self) -> dict:
        """Both learners' states as one flat dict (tensors and plain containers only)."""
        return merge_states(self.policy_learner.state_dict(), self.model_learner.state_dict() if self.model_learner else None)

    def load_state_dict(self, state: dict) -> None:
        expected = set(self.state_dict())
        if set(state) != expected:
            raise ValueError(f"agent state has parts {sorted(state)}, this agent expects {sorted(expected)}")
        policy_part, model_part = split_state(state)
        self.policy_learner.load_state_dict(policy_part)
        if self.model_learner is not None:
            self.model_learner.load_state_dict(model_part)


def build(config: AlgoConfig, obs_dim: int | ObsShape, act_dim: int, task: TaskSpec | str,
          device: str | torch.device = "cpu") -> Agent | MBPOAgent:
    """The agent `config` describes for a task (its TaskSpec, e.g. a TaskKind's `spec`, or a task
    id) with this observation size (or (C, H, W) image shape) and action size, on `device`."""
    task = task if isinstance(task, TaskSpec) else task_spec(task)
    shape, device = obs_shape(obs_dim), torch.device(device)
    if config.mbpo:
        if len(shape) != 1:
            raise ValueError(f"algo={config.algo!r} needs vector observations, not shape {shape}")
        return MBPOAgent(config, shape[0], act_dim, task, device)
    model = _place(make_model(config, shape, act_dim, task), shape, device)
    model_learner = make_model_learner(config, shape, act_dim, task, device, model) if config.learned_models else None
    return Agent(make_policy_learner(config, shape, act_dim, task, device, model), model_learner)
