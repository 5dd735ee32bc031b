"""The Agent: networks, optimisers and the two update calls every runtime drives.

`model_update(batch)` trains the world model (a no-op for the plain baselines and for GT);
`policy_update(batch)` does one critic step and, on its schedule, one actor (and temperature)
step plus the target-network updates. The maths is in `losses`; this file only wires inputs.
A batch is a dict of float32 tensors: obs (B, *obs_shape), action (B, act_dim) in [-1, 1],
reward (B,), next_obs (B, *obs_shape), terminated (B,) in {0, 1}. obs_shape is (obs_dim,) for
vector observations (MLP networks) or (C, H, W) for images (conv networks, PaintGym).
"""

from __future__ import annotations

import contextlib
import copy
from typing import Iterator

import numpy as np
import torch
from torch import nn

from afterstate_rl.envs import TaskSpec
from afterstate_rl.learners import losses
from afterstate_rl.learners.config import AlgoConfig
from afterstate_rl.learners.networks import DeterministicActor, GaussianActor, ObsShape, make_critic, obs_shape
from afterstate_rl.learners.world_model import GroundTruthModel, WorldModel

Batch = dict[str, torch.Tensor]
Metrics = dict[str, torch.Tensor]
CriticInput = tuple[torch.Tensor, torch.Tensor | None]  # critic(x, extra)


@contextlib.contextmanager
def frozen(*modules: nn.Module | None) -> Iterator[None]:
    """No weight gradients for these modules (the actor step must not update critic or models)."""
    params = [p for m in modules if m is not None for p in m.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def adam(params, lr: float) -> torch.optim.Adam:
    # The fused kernel updates all tensors in one pass: ~10% more SAC updates/s on one CPU thread.
    return torch.optim.Adam(params, lr=lr, fused=True)


def polyak(target: nn.Module, source: nn.Module, tau: float) -> None:
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


class Policy:
    """The acting half of an agent: the actor network and how it explores.

    Env workers hold only this. `act` takes observations (N, *obs_shape) and returns normalised
    actions (N, act_dim) in [-1, 1]: SAC samples π(·|s), TD3/DDPG add Gaussian noise to μ(s);
    `deterministic=True` returns μ(s) (tanh of the mean for SAC), as evaluation uses.
    """

    def __init__(self, config: AlgoConfig, obs_dim: int | ObsShape, act_dim: int, device: str | torch.device = "cpu") -> None:
        self.stochastic = config.base == "sac"
        self.noise = config.exploration_noise
        self.act_dim = act_dim
        self.device = torch.device(device)
        actor_cls = GaussianActor if self.stochastic else DeterministicActor
        self.actor: nn.Module = actor_cls(obs_dim, act_dim, config.hidden_sizes, config.encoder).to(self.device)

    @torch.inference_mode()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        if deterministic:
            action = self.actor(o)
        elif self.stochastic:
            action = self.actor.sample(o)[0]
        else:
            action = (self.actor(o) + self.noise * torch.randn(o.shape[0], self.act_dim, device=self.device)).clamp(-1.0, 1.0)
        return action.cpu().numpy()


class Agent:
    """One of sac, td3, ddpg, as-sac, as-td3, as-ddpg, built from its config and the task."""

    def __init__(self, config: AlgoConfig, obs_dim: int | ObsShape, act_dim: int, task: TaskSpec,
                 device: str | torch.device = "cpu") -> None:
        """`device`: where the networks live and the updates run; batches must be moved there."""
        self.config, self.obs_dim, self.act_dim, self.task = config, obs_dim, act_dim, task
        self.device = torch.device(device)
        c = config
        shape = obs_shape(obs_dim)
        images = len(shape) == 3
        self.is_sac = c.base == "sac"
        self.policy = Policy(c, obs_dim, act_dim, self.device)
        self.actor = self.policy.actor
        self.actor_target = None if self.is_sac else copy.deepcopy(self.actor).requires_grad_(False)
        self.actor_every = c.policy_delay if c.base == "td3" else 1

        self.model: nn.Module | None = None  # WorldModel, PaintWorldModel or GroundTruthModel
        self.learned_model = c.afterstate and c.models == "learned"
        if c.afterstate and c.models == "learned" and images:
            from afterstate_rl.learners.paint_model import PaintWorldModel

            if c.critic_input == "state-latent":
                raise ValueError("critic_input='state-latent' is not available for image observations: "
                                 "the cVAE's latent is inferred from the next canvas, which imagination does not have")
            self.model = PaintWorldModel(shape, act_dim, task.episode_steps, c.model_latent)
        elif c.afterstate and c.models == "learned":
            self.model = WorldModel(shape[0], act_dim, c.model_hidden, c.model_latent)
        elif c.afterstate:
            if task.gt_dynamics is None or task.gt_reward is None:
                raise ValueError(f"models='ground-truth' needs exact models; task {task.task_id} has none (only Pendulum-v1 does)")
            self.model = GroundTruthModel(task.gt_dynamics, task.gt_reward, task.gt_transition_reward)

        # Critic inputs: (observations stacked, vector appended).
        if not c.afterstate:
            copies, extra = 1, act_dim  # Q(s, a)
        elif c.critic_input == "afterstate":
            copies, extra = 1, 0  # V(s₁), SingleInput
        elif c.critic_input == "state-latent":
            copies, extra = 1, c.model_latent  # V(s, z), Latent
        else:
            copies, extra = 2, 0  # V(s, s₁)
        heads = 1 if c.base == "ddpg" else 2
        self.critic = make_critic(heads, shape, copies, extra, c.hidden_sizes, c.encoder)
        self.critic.to(self.device)
        if self.model is not None:
            self.model.to(self.device)
        if images:  # oneDNN convolutions run ~1.3x faster on channels-last weights (PaintGym 64x64 update)
            for module in (self.actor, self.critic, self.model):
                if module is not None:
                    module.to(memory_format=torch.channels_last)
            if self.actor_target is not None:
                self.actor_target.to(memory_format=torch.channels_last)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)

        self.actor_opt = adam(self.actor.parameters(), c.actor_lr)
        self.critic_opt = adam(self.critic.parameters(), c.critic_lr)
        self.model_opt = adam(self.model.parameters(), c.model_lr) if self.learned_model else None
        self.log_alpha = torch.tensor(float(np.log(c.init_alpha)), device=self.device, requires_grad=self.is_sac)
        self.alpha_opt = adam([self.log_alpha], c.alpha_lr) if self.is_sac else None
        self.target_entropy = -float(act_dim) if c.target_entropy is None else c.target_entropy
        self.policy_updates = 0
        self.model_updates = 0

    # ----- critic inputs -------------------------------------------------------------------
    def _afterstate_input(self, obs: torch.Tensor, afterstate: torch.Tensor) -> CriticInput:
        """(stacked observations, appended vector): s₁ (SingleInput), (s, s₁) stacked (features or
        image channels), or s with the latent z appended (Latent)."""
        if self.config.critic_input == "afterstate":
            return afterstate, None
        if self.config.critic_input == "state-latent":
            return obs, afterstate
        return torch.cat([obs, afterstate], 1), None

    def _real_input(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> CriticInput:
        """Critic input of a replayed transition: (s, a) plain; (s, s₁), s₁ or (s, z) afterstate."""
        if not self.config.afterstate:
            return obs, action
        if self.config.critic_input == "state-latent":
            with torch.no_grad():
                return self._afterstate_input(obs, self.model.latent(obs, action))
        return self._afterstate_input(obs, next_obs)

    def _imagine(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[CriticInput, torch.Tensor, torch.Tensor | float]:
        """One imagined step: (critic input of x̂ = f_trans(s, a) or z, f_rew(s, a), d̂ of x̂)."""
        next_obs, reward = self.model.step(obs, action)
        if self.config.critic_input == "state-latent":
            x = self._afterstate_input(obs, self.model.latent(obs, action))
        else:
            x = self._afterstate_input(obs, next_obs)
        terminal: torch.Tensor | float = 0.0
        if self.config.imagined_termination == "known":
            terminal = self.task.termination_fn(next_obs.detach()).float()
        return x, reward, terminal

    # ----- updates -------------------------------------------------------------------------
    def model_update(self, batch: Batch) -> Metrics:
        """One MSE step of the dynamics and reward models (learned variants only)."""
        if self.model_opt is None:
            return {}
        loss, metrics = self.model.loss(batch["obs"], batch["action"], batch["reward"], batch["next_obs"])
        self.model_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.model_opt.step()
        self.model_updates += 1
        return metrics

    def _next_action(self, next_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | float]:
        """a′ for the target: π sample (SAC), μ′ + clipped noise (TD3), μ′ (DDPG)."""
        if self.is_sac:
            return self.actor.sample(next_obs)
        action = self.actor_target(next_obs)
        if self.config.base == "td3":
            c = self.config
            noise = (torch.randn_like(action) * c.target_noise).clamp(-c.target_noise_clip, c.target_noise_clip)
            action = (action + noise).clamp(-1.0, 1.0)
        return action, 0.0

    @torch.no_grad()
    def td_target(self, batch: Batch) -> torch.Tensor:
        """The regression target y (B,) of the critic: Eq. 2 for afterstate agents, else the Bellman target."""
        c = self.config
        next_obs, terminated = batch["next_obs"], batch["terminated"]
        alpha = self.log_alpha.exp() if self.is_sac else 0.0
        next_action, next_log_prob = self._next_action(next_obs)
        if c.afterstate:
            x2, next_reward, terminal2 = self._imagine(next_obs, next_action)
            next_value = self.target_critic(*x2).min(0).values
            return losses.afterstate_target(terminated, next_reward, next_value, terminal2, next_log_prob, c.gamma, alpha)
        next_q = self.target_critic(next_obs, next_action).min(0).values
        return losses.q_target(batch["reward"], terminated, next_q, next_log_prob, c.gamma, alpha)

    def actor_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | float]:
        """The actor's loss (Eq. 3 for afterstate agents) and log π of its actions (0 if deterministic).

        Gradients reach only the actor: critic and models are frozen while it is built.
        """
        c = self.config
        alpha = self.log_alpha.detach().exp() if self.is_sac else 0.0
        with frozen(self.critic, self.model):
            penalty: torch.Tensor | float = 0.0
            if self.is_sac:
                action, log_prob = self.actor.sample(obs)
            elif c.action_penalty:
                pre_tanh = self.actor.pre_tanh(obs)
                action, log_prob = torch.tanh(pre_tanh), 0.0
                penalty = losses.action_penalty(pre_tanh, c.action_penalty)
            else:
                action, log_prob = self.actor(obs), 0.0
            if c.afterstate:
                x1, reward1, terminal1 = self._imagine(obs, action)
                values = self.critic(*x1)
                value = values.min(0).values if self.is_sac else values[0]  # TD3 and DDPG ascend head 1
                loss = losses.afterstate_actor_loss(value, reward1 if c.reward_in_actor else 0.0, terminal1, log_prob, c.gamma, alpha)
            else:
                values = self.critic(obs, action)
                loss = losses.actor_loss(values.min(0).values if self.is_sac else values[0], log_prob, alpha)
        return loss + penalty, log_prob

    def policy_update(self, batch: Batch) -> Metrics:
        """One critic step; every `actor_every`-th call also an actor, temperature and target step."""
        c = self.config
        obs, action, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        target = self.td_target(batch)
        critic_loss = losses.critic_loss(self.critic(*self._real_input(obs, action, next_obs)), target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.policy_updates += 1
        metrics: Metrics = {"critic_loss": critic_loss.detach()}
        if self.policy_updates % self.actor_every:
            return metrics

        actor_loss, log_prob = self.actor_loss(obs)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        metrics["actor_loss"] = actor_loss.detach()

        if self.is_sac:
            alpha_loss = losses.entropy_temperature_loss(self.log_alpha, log_prob, self.target_entropy)
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_opt.step()
            metrics["alpha"] = self.log_alpha.detach().exp()
        else:
            polyak(self.actor_target, self.actor, c.tau)
        polyak(self.target_critic, self.critic, c.tau)
        return metrics

    # ----- state ---------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        named = {"actor": self.actor, "critic": self.critic, "critic_target": self.target_critic}
        if self.actor_target is not None:
            named["actor_target"] = self.actor_target
        if self.learned_model:
            named["model"] = self.model
        return named

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        named = {"actor_opt": self.actor_opt, "critic_opt": self.critic_opt}
        if self.model_opt is not None:
            named["model_opt"] = self.model_opt
        if self.alpha_opt is not None:
            named["alpha_opt"] = self.alpha_opt
        return named

    def state_dict(self) -> dict:
        """Tensors and plain containers only, so `torch.load(weights_only=True)` can read it."""
        state = {name: m.state_dict() for name, m in self.modules().items()}
        state.update({name: o.state_dict() for name, o in self.optimizers().items()})
        state["log_alpha"] = self.log_alpha.detach().clone()
        state["counters"] = {"policy_updates": self.policy_updates, "model_updates": self.model_updates}
        return state

    def load_state_dict(self, state: dict) -> None:
        expected = set(self.modules()) | set(self.optimizers()) | {"log_alpha", "counters"}
        if set(state) != expected:
            raise ValueError(f"agent state has parts {sorted(state)}, this agent expects {sorted(expected)}")
        for name, m in self.modules().items():
            m.load_state_dict(state[name])
        for name, o in self.optimizers().items():
            o.load_state_dict(state[name])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.policy_updates = int(state["counters"]["policy_updates"])
        self.model_updates = int(state["counters"]["model_updates"])
