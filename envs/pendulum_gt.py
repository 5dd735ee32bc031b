"""Ground-truth Pendulum-v1 models (the GT variant), differentiable torch ports of Gymnasium's step.

Both take the agent's *normalised* action a ∈ [-1, 1] (what `make_vector` envs accept) and
rescale it to the torque u = 2·a ∈ [-2, 2] N·m, as the env's RescaleAction wrapper does.
Observations are [cos θ, sin θ, θ̇] with θ̇ in rad/s; the time step is 0.05 s.

Shapes: obs (B, 3), action (B, 1) -> next_obs (B, 3), reward (B,).
"""

from __future__ import annotations

import torch

GRAVITY = 10.0
MASS = 1.0
LENGTH = 1.0
DT = 0.05
MAX_SPEED = 8.0
MAX_TORQUE = 2.0

def _angle_and_torque(obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    theta = torch.atan2(obs[:, 1], obs[:, 0])  # already in [-π, π]: angle_normalize is the identity
    torque = (action[:, 0] * MAX_TORQUE).clamp(-MAX_TORQUE, MAX_TORQUE)
    return theta, torque

def pendulum_dynamics(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Exact next observation of Pendulum-v1 for (obs, normalised action)."""
    theta, torque = _angle_and_torque(obs, action)
    theta_dot = obs[:, 2]
    new_theta_dot = theta_dot + (
        3.0 * GRAVITY / (2.0 * LENGTH) * torch.sin(theta) + 3.0 / (MASS * LENGTH**2) * torque
    ) * DT
    new_theta_dot = new_theta_dot.clamp(-MAX_SPEED, MAX_SPEED)
    new_theta = theta + new_theta_dot * DT
    return torch.stack([torch.cos(new_theta), torch.sin(new_theta), new_theta_dot], dim=1)

def pendulum_reward(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Exact reward of Pendulum-v1: −(θ² + 0.1·θ̇² + 0.001·u²), θ normalised to [-π, π]."""
    theta, torque = _angle_and_torque(obs, action)
    return -(theta**2 + 0.1 * obs[:, 2] ** 2 + 0.001 * torque**2)

