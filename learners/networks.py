"""Actor and critic networks. MLP critics are ensembles evaluated in one batched matmul per layer;
image observations get the conv networks of `conv_networks`."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from afterstate_rl.learners.layers import mlp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class EnsembleLinear(nn.Module):
    """`n` independent Linear layers applied as one bmm. Input (n, B, in) or (B, in) shared."""

    def __init__(self, n: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim))
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default init, per member
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            x = x.expand(self.weight.shape[0], *x.shape)
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleCritic(nn.Module):
    """`n` value heads on the same input: (B, in_dim) -> (n, B). Twin critics are n = 2."""

    def __init__(self, n: int, in_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        dims = (in_dim, *hidden, 1)
        self.layers = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(dims[:-1], dims[1:]))

    def forward(self, x: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, in_dim − E) and an optional extra (B, E) appended to it (the action of Q(s, a))."""
        if extra is not None:
            x = torch.cat([x, extra], -1)
        for layer in self.layers[:-1]:
            x = layer(x).relu_()  # in place: a fresh (n, B, 256) tensor per ReLU costs ~15% of a critic step
        return self.layers[-1](x).squeeze(-1)


ObsShape = tuple[int, ...]  # (obs_dim,) for vector observations, (C, H, W) for images


def obs_shape(obs_dim: int | ObsShape) -> ObsShape:
    """(obs_dim,) for an int, else the shape as a tuple of ints."""
    return (int(obs_dim),) if isinstance(obs_dim, (int, np.integer)) else tuple(int(d) for d in obs_dim)


def actor_body(obs_dim: int | ObsShape, out_dim: int, hidden: tuple[int, ...], encoder: str) -> nn.Module:
    """An MLP on vector observations; a conv encoder then an MLP on images."""
    obs_shape_ = obs_shape(obs_dim)
    if len(obs_shape_) == 1:
        return mlp(obs_shape_[0], hidden, out_dim)
    from afterstate_rl.learners.conv_networks import FEATURES, ConvEncoder

    return nn.Sequential(ConvEncoder(obs_shape_[0], obs_shape_[-1], encoder), mlp(FEATURES, hidden, out_dim))


def make_critic(heads: int, obs_shape: ObsShape, copies: int, extra_dim: int, hidden: tuple[int, ...], encoder: str) -> nn.Module:
    """`heads` critics on `copies` observations stacked (features of vectors, channels of images)
    plus an `extra_dim` vector; called as critic(x, extra) -> (heads, B)."""
    if len(obs_shape) == 1:
        return EnsembleCritic(heads, copies * obs_shape[0] + extra_dim, hidden)
    from afterstate_rl.learners.conv_networks import ConvEnsembleCritic

    return ConvEnsembleCritic(heads, copies * obs_shape[0], obs_shape[-1], extra_dim, hidden, encoder)


class DeterministicActor(nn.Module):
    """μ(s) ∈ [-1, 1]^act_dim (TD3, DDPG)."""

    def __init__(self, obs_dim: int | ObsShape, act_dim: int, hidden: tuple[int, ...], encoder: str = "small") -> None:
        super().__init__()
        self.net = actor_body(obs_dim, act_dim, hidden, encoder)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))

    def pre_tanh(self, obs: torch.Tensor) -> torch.Tensor:
        """u with μ(s) = tanh(u), (B, act_dim)."""
        return self.net(obs)


class GaussianActor(nn.Module):
    """Tanh-squashed Gaussian π(·|s) (SAC). `sample` returns (action (B, A), log π (B,))."""

    def __init__(self, obs_dim: int | ObsShape, act_dim: int, hidden: tuple[int, ...], encoder: str = "small") -> None:
        super().__init__()
        self.net = actor_body(obs_dim, 2 * act_dim, hidden, encoder)

    def _mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(mean), used for evaluation."""
        return torch.tanh(self._mean_log_std(obs)[0])

    def sample_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The action of `sample` alone, from the same noise draw: acting needs no log π."""
        mean, log_std = self._mean_log_std(obs)
        return torch.tanh(mean + log_std.exp() * torch.randn_like(mean))

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self._mean_log_std(obs)
        std = log_std.exp()
        noise = torch.randn_like(mean)
        pre_tanh = mean + std * noise
        action = torch.tanh(pre_tanh)
        # log N(pre_tanh; mean, std) − Σ log(1 − tanh²), the latter in the stable softplus form.
        log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))).sum(-1)
        return action, log_prob
