"""Known termination functions of the supported tasks, in torch, on (batched) observations.

The afterstate critic target (the paper's Eq. 2, `learners/losses.py`) evaluates V' at an *imagined* next state
x̂₂ = f_trans(s₁, a′). Whether that imagined step ends the episode is decided here, from the
imagined observation alone, with the same health checks the Gymnasium v5 environments apply
(default env parameters, positions excluded from the observation, as `make_vector` builds them).
Time limits are never termination: they are handled as truncation and bootstrapped through.

Each function maps observations of shape (B, obs_dim) to a bool tensor of shape (B,).
"""

from __future__ import annotations

from typing import Callable

import torch

TerminationFn = Callable[[torch.Tensor], torch.Tensor]


def never_terminates(next_obs: torch.Tensor) -> torch.Tensor:
    """Pendulum, HalfCheetah, Swimmer, Reacher, Pusher: episodes end only by time limit."""
    return torch.zeros(next_obs.shape[0], dtype=torch.bool, device=next_obs.device)


def hopper_terminated(next_obs: torch.Tensor) -> torch.Tensor:
    # obs = [z, angle, joint angles, velocities]; Hopper-v5 is_healthy().
    z, angle = next_obs[:, 0], next_obs[:, 1]
    state_ok = ((next_obs[:, 1:] > -100.0) & (next_obs[:, 1:] < 100.0)).all(dim=1)
    healthy = state_ok & (z > 0.7) & (angle > -0.2) & (angle < 0.2)
    return ~healthy


def walker2d_terminated(next_obs: torch.Tensor) -> torch.Tensor:
    z, angle = next_obs[:, 0], next_obs[:, 1]
    healthy = (z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0)
    return ~healthy


def ant_terminated(next_obs: torch.Tensor) -> torch.Tensor:
    z = next_obs[:, 0]
    healthy = torch.isfinite(next_obs).all(dim=1) & (z >= 0.2) & (z <= 1.0)
    return ~healthy


def humanoid_terminated(next_obs: torch.Tensor) -> torch.Tensor:
    z = next_obs[:, 0]
    healthy = (z > 1.0) & (z < 2.0)
    return ~healthy
