"""Learned dynamics and reward models (paper appendix D.2), and the ground-truth stand-in (GT).

Both learned models are encoder Linear(s+a, 256)-ReLU-Linear(256, 32) then decoder
Linear(32, 256)-ReLU-Linear(256, out). Inputs are normalised: the observation by running
mean/std of replay observations (actions are already in [-1, 1]). The dynamics model predicts
the *change* Δs = s₁ − s, normalised by running statistics of Δs, and returns s + Δs (or, with
dynamics_target=next_state, the paper's form, the normalised s₁ itself); the reward model
predicts the normalised reward. Losses are MSE in the normalised units, so every
output dimension weighs the same. Running statistics live in buffers: they travel with the
weights (state_dict) and are updated only by `loss` (i.e. by the model learner).
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn
from torch.nn import functional as F

ModelFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
DYNAMICS_TARGETS = ("delta", "next_state")


class RunningNorm(nn.Module):
    """Per-feature running mean and variance (Chan et al.'s parallel merge of batch moments)."""

    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros(()))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        n = x.shape[0]
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * (n / total)
        self.var.copy_((self.var * self.count + batch_var * n + delta.pow(2) * self.count * n / total) / total)
        self.count.copy_(total)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / (self.var + self.eps).sqrt()

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * (self.var + self.eps).sqrt() + self.mean


class EncoderDecoder(nn.Module):
    """Appendix D.2: (s, a) -> z (latent_dim) -> out. `encode` exposes z for the Latent critic."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 256, latent: int = 32) -> None:
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, latent))
        self.decoder = nn.Sequential(nn.Linear(latent, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(x))


class WorldModel(nn.Module):
    """f_trans(s, a) ≈ s₁ and f_rew(s, a) ≈ r, trained with MSE on replay batches.

    Shapes: obs (B, obs_dim), action (B, act_dim) in [-1, 1]; next_obs (B, obs_dim); reward (B,).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, latent: int = 32, termination: bool = False,
                 target: str = "delta") -> None:
        super().__init__()
        if target not in DYNAMICS_TARGETS:
            raise ValueError(f"dynamics target {target!r} is not one of {', '.join(DYNAMICS_TARGETS)}")
        # "delta": the decoder predicts the normalised change Δs = s₁ − s; "next_state": the
        # normalised s₁ itself, as the paper's autoencoder reconstructs it (D.2).
        self.target = target
        self.obs_norm = RunningNorm(obs_dim)
        self.delta_norm = RunningNorm(obs_dim)
        self.reward_norm = RunningNorm(1)
        self.dynamics = EncoderDecoder(obs_dim + act_dim, obs_dim, hidden, latent)
        self.reward_model = EncoderDecoder(obs_dim + act_dim, 1, hidden, latent)
        # imagined_termination=learned: P(terminated | s₁), a classifier on the normalised next state
        # (the known termination functions are functions of s₁ too), trained on the replayed flags.
        self.termination = (nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))
                            if termination else None)

    def terminal(self, next_obs: torch.Tensor) -> torch.Tensor:
        """1.0 where the termination classifier calls s₁ terminal (P > 0.5), else 0.0; shape (B,)."""
        return (self.termination(self.obs_norm.normalize(next_obs)).squeeze(-1) > 0.0).float()

    def _inputs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.obs_norm.normalize(obs), action], dim=-1)

    def latent(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """z = enc_trans(s, a), shape (B, latent)."""
        return self.dynamics.encoder(self._inputs(obs, action))

    def step(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(f_trans(s, a), f_rew(s, a)), sharing the normalised input."""
        next_obs, reward, _ = self.latent_step(obs, action)
        return next_obs, reward

    def _next_obs(self, obs: torch.Tensor, decoded: torch.Tensor) -> torch.Tensor:
        if self.target == "next_state":
            return self.obs_norm.denormalize(decoded)
        return obs + self.delta_norm.denormalize(decoded)

    def transition(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """f_trans(s, a) alone."""
        return self._next_obs(obs, self.dynamics(self._inputs(obs, action)))

    def latent_step(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(f_trans(s, a), f_rew(s, a), z = enc_trans(s, a)): one encoder pass for the Latent critics."""
        x = self._inputs(obs, action)
        z = self.dynamics.encoder(x)
        next_obs = self._next_obs(obs, self.dynamics.decoder(z))
        return next_obs, self.reward_norm.denormalize(self.reward_model(x)).squeeze(-1), z

    def loss(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor,
             terminated: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """MSE of both models in normalised units (and with a termination classifier, its
        class-balanced BCE on `terminated` (B,)); updates the running statistics first."""
        delta = next_obs - obs
        self.obs_norm.update(obs)
        self.delta_norm.update(delta)
        self.reward_norm.update(reward.unsqueeze(-1))
        x = self._inputs(obs, action)
        target = self.obs_norm.normalize(next_obs) if self.target == "next_state" else self.delta_norm.normalize(delta)
        dynamics_loss = F.mse_loss(self.dynamics(x), target)
        reward_loss = F.mse_loss(self.reward_model(x).squeeze(-1), self.reward_norm.normalize(reward.unsqueeze(-1)).squeeze(-1))
        metrics = {"dynamics_loss": dynamics_loss.detach(), "reward_loss": reward_loss.detach()}
        loss = dynamics_loss + reward_loss
        if self.termination is not None and terminated is not None:
            termination_loss, counts = self.termination_loss(next_obs, terminated)
            loss = loss + termination_loss
            metrics.update(termination_loss=termination_loss.detach(), **counts)
        return loss, metrics

    def termination_loss(self, next_obs: torch.Tensor, terminated: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """BCE of P(terminated | s₁), the rare positives weighted by the square root of the
        negatives-to-positives ratio (full balancing would trade most of the precision for recall;
        none learns the rare class slowly); and this batch's confusion counts, predicted before
        the step (precision = tp / (tp + fp), recall = tp / (tp + fn) over a logging window)."""
        logits = self.termination(self.obs_norm.normalize(next_obs)).squeeze(-1)
        positives = terminated.sum()
        weight = ((terminated.numel() - positives) / positives.clamp(min=1.0)).clamp(1.0, 1e6).sqrt().detach()
        loss = F.binary_cross_entropy_with_logits(logits, terminated, pos_weight=weight)
        predicted = (logits.detach() > 0.0).float()
        return loss, {"termination_tp": (predicted * terminated).sum(), "termination_fp": (predicted * (1 - terminated)).sum(),
                      "termination_fn": ((1 - predicted) * terminated).sum()}


class GroundTruthModel(nn.Module):
    """GT variant: the task's exact, differentiable dynamics and reward in place of learned ones."""

    def __init__(self, dynamics: ModelFn, reward: ModelFn, transition_reward: ModelFn | None = None) -> None:
        super().__init__()
        self._dynamics, self._reward = dynamics, reward
        self.transition_reward = transition_reward  # (obs, next obs) -> reward: the task's, e.g. PaintGym's WGAN reward

    def transition(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """f_trans(s, a) alone."""
        return self._dynamics(obs, action)

    def step(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(f_trans(s, a), f_rew(s, a)); the reward from (s, s₁) when the task has that form,
        so PaintGym renders each imagined stroke once."""
        next_obs = self._dynamics(obs, action)
        if self.transition_reward is not None:
            return next_obs, self.transition_reward(obs, next_obs)
        return next_obs, self._reward(obs, action)
