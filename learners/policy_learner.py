"""The policy learner: critic, actor and temperature updates (paper Eq. 2 and 3; maths in `losses`).

Two choices are made once, at construction, and never compared again on the update path:
  - the actor-critic rule (SACRule, or DeterministicRule for TD3 and DDPG): how a′ is drawn for
    the target, how the actor acts inside its loss, which critic head it ascends, what follows
    an actor step (temperature step, or the actor target's Polyak step);
  - the value (QValue for the plain baselines, AfterstateValue for the AS algorithms with their
    SingleInput / Latent / AR variants): what the critic sees and how targets and actor
    objectives are built — through imagined steps of the world model for afterstate agents.
"""

from __future__ import annotations

import copy
from typing import Callable

import numpy as np
import torch
from torch import nn

from afterstate_rl.envs import TaskSpec
from afterstate_rl.learners import losses
from afterstate_rl.learners.batch import Batch
from afterstate_rl.learners.algorithms.spec import AlgoConfig  # the config's type; its module imports the algorithms, which import this
from afterstate_rl.learners.networks import DeterministicActor, GaussianActor, ObsShape, make_critic
from afterstate_rl.learners.optim import adam, evaluating, fp32_precision, frozen, mode_matters, polyak

Metrics = dict[str, torch.Tensor]
CriticInput = tuple[torch.Tensor, torch.Tensor | None]  # critic(x, extra)
Scalar = torch.Tensor | float


class Policy:
    """The acting half of an agent: the actor network and how it explores.

    Env workers hold only this. `act` takes observations (N, *obs_shape) and returns normalised
    actions (N, act_dim) in [-1, 1]: SAC samples π(·|s), TD3/DDPG add Gaussian noise to μ(s);
    `deterministic=True` returns μ(s) (tanh of the mean for SAC), as evaluation uses.
    """

    def __init__(self, config: AlgoConfig, obs_dim: int | ObsShape, act_dim: int, device: str | torch.device = "cpu") -> None:
        self.stochastic = config.spec.stochastic_actor
        self.noise = config.exploration_noise
        self.act_dim = act_dim
        self.device = torch.device(device)
        actor_cls = GaussianActor if self.stochastic else DeterministicActor
        self.actor: nn.Module = actor_cls(obs_dim, act_dim, config.hidden_sizes, config.encoder).to(self.device)

    @torch.inference_mode()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Acting is in eval mode: each observation's action is its own, whatever the batch."""
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        if not mode_matters(self.actor):  # the per-step path of MLP actors: no mode to switch
            return self._act(o, deterministic)
        with evaluating(self.actor):
            return self._act(o, deterministic)

    def _act(self, o: torch.Tensor, deterministic: bool) -> np.ndarray:
        if deterministic:
            action = self.actor(o)
        elif self.stochastic:
            action = self.actor.sample_action(o)
        else:
            action = (self.actor(o) + self.noise * torch.randn(o.shape[0], self.act_dim, device=self.device)).clamp(-1.0, 1.0)
        return action.cpu().numpy()

    def act_deterministic(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs, deterministic=True)


# ----- actor-critic rules ------------------------------------------------------------------
class SACRule:
    """SAC: a′ ~ π(·|s₁) with −α·log π, the actor ascends the min of twin heads, α is tuned to
    the target entropy after every actor step."""

    heads, actor_every = 2, 1

    def __init__(self, config: AlgoConfig, actor: nn.Module, log_alpha: torch.Tensor, act_dim: int) -> None:
        self.actor, self.log_alpha = actor, log_alpha.requires_grad_(True)
        self.alpha_opt = adam([log_alpha], config.alpha_lr)
        self.target_entropy = -float(act_dim) if config.target_entropy is None else config.target_entropy

    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def next_action(self, next_obs: torch.Tensor) -> tuple[torch.Tensor, Scalar]:
        return self.actor.sample(next_obs)

    def actor_action(self, obs: torch.Tensor) -> tuple[torch.Tensor, Scalar, Scalar]:
        """(a, log π(a|s), penalty) for the actor's loss."""
        action, log_prob = self.actor.sample(obs)
        return action, log_prob, 0.0

    def ascended(self, values: torch.Tensor) -> torch.Tensor:
        return values.min(0).values

    def after_actor_step(self, log_prob: Scalar, metrics: Metrics) -> None:
        # The temperature loss is linear in log α: its gradient is set directly, without an autograd pass.
        self.log_alpha.grad = losses.entropy_temperature_grad(log_prob, self.target_entropy)
        self.alpha_opt.step()
        metrics["alpha"] = self.log_alpha.detach().exp()

    def modules(self) -> dict[str, nn.Module]:
        return {}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"alpha_opt": self.alpha_opt}


class DeterministicRule:
    """TD3 (target smoothing noise, delayed actor, twin heads) and DDPG (none of these, one head):
    a′ = μ′(s₁) (+ clipped noise), the actor ascends head 1, μ′ follows μ by Polyak averaging."""

    def __init__(self, config: AlgoConfig, actor: nn.Module, target_noise: float, actor_every: int, heads: int) -> None:
        self.actor, self.tau = actor, config.tau
        self.actor_target = copy.deepcopy(actor).requires_grad_(False).eval()  # targets are computed in eval mode
        self.target_noise, self.noise_clip = target_noise, config.target_noise_clip
        self.actor_every, self.heads, self.penalty = actor_every, heads, config.action_penalty

    def alpha(self) -> float:
        return 0.0

    def next_action(self, next_obs: torch.Tensor) -> tuple[torch.Tensor, Scalar]:
        action = self.actor_target(next_obs)
        if self.target_noise:
            noise = (torch.randn_like(action) * self.target_noise).clamp(-self.noise_clip, self.noise_clip)
            action = (action + noise).clamp(-1.0, 1.0)
        return action, 0.0

    def actor_action(self, obs: torch.Tensor) -> tuple[torch.Tensor, Scalar, Scalar]:
        if not self.penalty:
            return self.actor(obs), 0.0, 0.0
        pre_tanh = self.actor.pre_tanh(obs)
        return torch.tanh(pre_tanh), 0.0, losses.action_penalty(pre_tanh, self.penalty)

    def ascended(self, values: torch.Tensor) -> torch.Tensor:
        return values[0]  # TD3 and DDPG ascend head 1

    def after_actor_step(self, log_prob: Scalar, metrics: Metrics) -> None:
        polyak(self.actor_target, self.actor, self.tau)

    def modules(self) -> dict[str, nn.Module]:
        return {"actor_target": self.actor_target}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {}


def make_rule(config: AlgoConfig, actor: nn.Module, log_alpha: torch.Tensor, act_dim: int) -> SACRule | DeterministicRule:
    """The actor-critic rule of the algorithm's spec (learners.algorithms: sac, td3, ddpg, ...)."""
    if config.spec.rule is None:
        raise ValueError(f"algo={config.algo!r} has no actor-critic rule: it scores candidate actions (a candidate learner)")
    return config.spec.rule(config, actor, log_alpha, act_dim)


# ----- values ------------------------------------------------------------------------------
class QValue:
    """Plain baselines: Q(s, a), the Bellman target r + γ(1 − d₁)·Q′(s₁, a′)."""

    model = None

    def __init__(self, config: AlgoConfig) -> None:
        self.gamma = config.gamma

    @staticmethod
    def layout(config: AlgoConfig, act_dim: int) -> tuple[int, int]:
        return 1, act_dim  # one observation copy, the action appended

    def real_input(self, batch: Batch) -> CriticInput:
        return batch.obs, batch.action

    def target(self, batch: Batch, next_action: torch.Tensor, next_log_prob: Scalar, target_critic: nn.Module, alpha: Scalar) -> torch.Tensor:
        next_q = target_critic(batch.next_obs, next_action).min(0).values
        return losses.q_target(batch.reward, batch.terminated, next_q, next_log_prob, self.gamma, alpha)

    def actor_loss(self, obs: torch.Tensor, action: torch.Tensor, log_prob: Scalar, critic: nn.Module,
                   ascended: Callable[[torch.Tensor], torch.Tensor], alpha: Scalar) -> torch.Tensor:
        return losses.actor_loss(ascended(critic(obs, action)), log_prob, alpha)


class AfterstateValue:
    """AS algorithms: Q(s, a) = f_rew(s, a) + γ·V(s, f_trans(s, a)) with V the critic.

    Variants fixed here: critic_input (V(s, s₁) stacked, V(s₁) SingleInput, or V(s, z) Latent),
    reward_in_actor (AR), imagined_termination ("known": V′ masked at imagined terminal states
    by the task's termination function; "value": V's own (1 − d₁) training is trusted).
    """

    def __init__(self, config: AlgoConfig, model: nn.Module, task: TaskSpec) -> None:
        self.model, self.gamma = model, config.gamma
        self.reward_in_actor = 1.0 if config.reward_in_actor else 0.0
        inputs: dict[str, Callable[[torch.Tensor, torch.Tensor], CriticInput]] = {
            "afterstate": lambda obs, x: (x, None),
            "state-latent": lambda obs, z: (obs, z),
            "latent": lambda obs, z: (z, None),
            "state-afterstate": lambda obs, x: (torch.cat([obs, x], 1), None),
        }
        self.critic_input = inputs[config.critic_input]
        self.latent = config.critic_input in ("state-latent", "latent")
        termination = task.termination_fn
        self.terminal: Callable[[torch.Tensor], Scalar] = {
            "known": lambda next_obs: termination(next_obs.detach()).float(),
            "learned": lambda next_obs: self.model.terminal(next_obs.detach()),  # the world model's classifier
            "value": lambda next_obs: 0.0,
        }[config.imagined_termination]

    @staticmethod
    def layout(config: AlgoConfig, act_dim: int) -> tuple[int, int]:
        return {"afterstate": (1, 0), "state-latent": (1, config.model_latent), "latent": (0, config.model_latent),
                "state-afterstate": (2, 0)}[config.critic_input]

    def real_input(self, batch: Batch) -> CriticInput:
        """V's input for a replayed transition: the real s₁ (or the latent of (s, a))."""
        if self.latent:
            with torch.no_grad():
                return self.critic_input(batch.obs, self.model.latent(batch.obs, batch.action))
        return self.critic_input(batch.obs, batch.next_obs)

    def imagine(self, obs: torch.Tensor, action: torch.Tensor, with_reward: bool = True) -> tuple[CriticInput, Scalar, Scalar]:
        """One imagined step: (critic input of x̂ = f_trans(s, a) or z, f_rew(s, a), d̂ of x̂).
        `with_reward=False` returns 0 for f_rew and, where the model can (`transition`), does
        not run f_rew at all: the actor's objective without AR has no use for it."""
        if self.latent:
            next_obs, reward, z = self.model.latent_step(obs, action)
            return self.critic_input(obs, z), reward, self.terminal(next_obs)
        transition = None if with_reward else getattr(self.model, "transition", None)
        if transition is not None:
            next_obs, reward = transition(obs, action), 0.0
        else:
            next_obs, reward = self.model.step(obs, action)
        return self.critic_input(obs, next_obs), reward, self.terminal(next_obs)

    def target(self, batch: Batch, next_action: torch.Tensor, next_log_prob: Scalar, target_critic: nn.Module, alpha: Scalar) -> torch.Tensor:
        x2, next_reward, terminal2 = self.imagine(batch.next_obs, next_action)
        next_value = target_critic(*x2).min(0).values
        return losses.afterstate_target(batch.terminated, next_reward, next_value, terminal2, next_log_prob, self.gamma, alpha)

    def actor_loss(self, obs: torch.Tensor, action: torch.Tensor, log_prob: Scalar, critic: nn.Module,
                   ascended: Callable[[torch.Tensor], torch.Tensor], alpha: Scalar) -> torch.Tensor:
        x1, reward1, terminal1 = self.imagine(obs, action, with_reward=bool(self.reward_in_actor))
        return losses.afterstate_actor_loss(ascended(critic(*x1)), self.reward_in_actor * reward1, terminal1, log_prob, self.gamma, alpha)


# ----- the learner -------------------------------------------------------------------------
class PolicyLearner:
    """Critic and actor (and SAC's temperature) of one algorithm; publishes the actor as "actor".

    `model`: the world model afterstate agents imagine with (the model learner's own module in
    one process, a copy refreshed by `load_model` under Ray, or the GT model); None for the
    plain baselines. Networks live on `device`; `update` moves batches there.
    """

    publishes = "actor"

    def __init__(self, config: AlgoConfig, obs_shape: ObsShape, act_dim: int, task: TaskSpec, model: nn.Module | None,
                 device: str | torch.device = "cpu") -> None:
        self.config, self.device = config, torch.device(device)
        self.policy = Policy(config, obs_shape, act_dim, self.device)
        self.actor = self.policy.actor
        self.value = AfterstateValue(config, model, task) if config.afterstate else QValue(config)
        # Every algorithm keeps log α (unused by TD3/DDPG), so every checkpoint has one layout.
        self.log_alpha = torch.tensor(float(np.log(config.init_alpha)), device=self.device)
        self.rule = make_rule(config, self.actor, self.log_alpha, act_dim)
        copies, extra = self.value.layout(config, act_dim)
        self.critic = make_critic(self.rule.heads, tuple(obs_shape), copies, extra, config.hidden_sizes, config.encoder).to(self.device)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False).eval()  # targets are computed in eval mode
        self.actor_opt = adam(self.actor.parameters(), config.actor_lr)
        self.critic_opt = adam(self.critic.parameters(), config.critic_lr)
        self.needs: tuple[str, ...] = ("model",) if config.has_model_learner and model is not None else ()  # published by a model learner
        self.updates = 0

    @property
    def model(self) -> nn.Module | None:
        return self.value.model

    @model.setter
    def model(self, model: nn.Module) -> None:
        self.value.model = model

    @torch.no_grad()
    def td_target(self, batch: Batch) -> torch.Tensor:
        """The critic's regression target y (B,): Eq. 2 for afterstate agents, else the Bellman target."""
        with evaluating(self.actor, self.model):  # train mode is for the network being trained only
            next_action, next_log_prob = self.rule.next_action(batch.next_obs)
            return self.value.target(batch, next_action, next_log_prob, self.target_critic, self.rule.alpha())

    def actor_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, Scalar]:
        """The actor's loss (Eq. 3 for afterstate agents) and log π of its actions (0 if deterministic).
        Gradients reach only the actor: critic and models are frozen while it is built."""
        with frozen(self.critic, self.model), evaluating(self.critic, self.model):
            action, log_prob, penalty = self.rule.actor_action(obs)
            loss = self.value.actor_loss(obs, action, log_prob, self.critic, self.rule.ascended, self.rule.alpha())
        return loss + penalty, log_prob

    def update(self, batch: Batch) -> Metrics:
        """One critic step; every `actor_every`-th call also an actor, temperature and target step,
        at the config's fp32_precision."""
        with fp32_precision(self.config.fp32_precision):
            return self._update(batch.to(self.device))

    def _update(self, batch: Batch) -> Metrics:
        target = self.td_target(batch)
        critic_loss = losses.critic_loss(self.critic(*self.value.real_input(batch)), target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        metrics: Metrics = {"critic_loss": critic_loss.detach()}
        if self.updates % self.rule.actor_every:
            return metrics

        actor_loss, log_prob = self.actor_loss(batch.obs)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        metrics["actor_loss"] = actor_loss.detach()
        self.rule.after_actor_step(log_prob, metrics)
        polyak(self.target_critic, self.critic, self.config.tau)
        return metrics

    # ----- weights and state -----------------------------------------------------------------
    def weights(self) -> dict:
        """What env workers load: the actor's state dict."""
        return self.actor.state_dict()

    def load_model(self, state: dict) -> None:
        """Newer weights of the world model, published by the model learner."""
        self.model.load_state_dict(state)

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.target_critic, **self.rule.modules()}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor_opt": self.actor_opt, "critic_opt": self.critic_opt, **self.rule.optimizers()}

    def state_dict(self) -> dict:
        """Tensors and plain containers only, so `torch.load(weights_only=True)` can read it."""
        state = {name: m.state_dict() for name, m in self.modules().items()}
        state.update({name: o.state_dict() for name, o in self.optimizers().items()})
        state["log_alpha"] = self.log_alpha.detach().clone()
        state["counters"] = {"policy_updates": self.updates}
        return state

    def load_state_dict(self, state: dict) -> None:
        for name, m in self.modules().items():
            m.load_state_dict(state[name])
        for name, o in self.optimizers().items():
            o.load_state_dict(state[name])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.updates = int(state["counters"]["policy_updates"])
