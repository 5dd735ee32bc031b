"""Every loss of every algorithm, as pure functions of tensors. Shapes: B batch, n critic heads.

Equation numbers refer to the afterstate paper: Eq. 2 the afterstate critic, Eq. 3 its actor.
The plain baselines use the standard SAC (Haarnoja et al. 2018), TD3 (Fujimoto et al. 2018) and
DDPG (Lillicrap et al. 2016) targets. Here d₁ = 1 only when s₁ *terminated* the episode: a
time-limit truncation keeps d₁ = 0 and is bootstrapped through. α = 0 turns the SAC forms into
the deterministic TD3/DDPG ones.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def q_target(
    reward: torch.Tensor,  # (B,) r
    terminated: torch.Tensor,  # (B,) d₁ ∈ {0, 1}
    next_q: torch.Tensor,  # (B,) min_i Q'_i(s₁, a′)
    next_log_prob: torch.Tensor | float,  # (B,) log π(a′|s₁); 0 for TD3/DDPG
    gamma: float,
    alpha: torch.Tensor | float,
) -> torch.Tensor:
    """Plain soft Bellman target: y = r + γ(1 − d₁)(min_i Q'_i(s₁, a′) − α log π(a′|s₁))."""
    return reward + gamma * (1.0 - terminated) * (next_q - alpha * next_log_prob)


def afterstate_target(
    terminated: torch.Tensor,  # (B,) d₁
    next_reward: torch.Tensor,  # (B,) f_rew(s₁, a′)
    next_value: torch.Tensor,  # (B,) min_i V'_i(s₁, x̂₂), x̂₂ = f_trans(s₁, a′) or its latent
    imagined_terminated: torch.Tensor | float,  # (B,) d̂₂ of x̂₂ from a known termination fn, or 0
    next_log_prob: torch.Tensor | float,  # (B,) log π(a′|s₁); 0 for TD3/DDPG
    gamma: float,
    alpha: torch.Tensor | float,
) -> torch.Tensor:
    """Eq. 2: y = (1 − d₁)[f_rew(s₁, a′) + γ(1 − d̂₂)·min_i V'_i(s₁, x̂₂) − α log π(a′|s₁)].

    The real reward r of (s, a) does not appear: V(s, s₁) values only what comes after s₁.
    The (1 − d₁) factor is what teaches V that a terminal afterstate is worth nothing.
    """
    bracket = next_reward + gamma * (1.0 - imagined_terminated) * next_value - alpha * next_log_prob
    return (1.0 - terminated) * bracket


def critic_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Σ_i MSE(head_i, y): predicted (n, B), target (B,) (no gradient into the target)."""
    return F.mse_loss(predicted, target.detach().expand_as(predicted), reduction="none").mean(1).sum()


def actor_loss(q: torch.Tensor, log_prob: torch.Tensor | float, alpha: torch.Tensor | float) -> torch.Tensor:
    """Plain actor: minimise E[α log π(a|s) − Q(s, a)], a = μ(s) or a ~ π(·|s)."""
    return (alpha * log_prob - q).mean()


def afterstate_actor_loss(
    value: torch.Tensor,  # (B,) V(s, x̂₁), x̂₁ = f_trans(s, μ(s)), gradients flowing through f_trans
    reward: torch.Tensor | float,  # (B,) f_rew(s, μ(s)) when AR is on, else 0
    imagined_terminated: torch.Tensor | float,  # (B,) d̂₁ of x̂₁, or 0
    log_prob: torch.Tensor | float,  # (B,) log π(a|s); 0 for TD3/DDPG
    gamma: float,
    alpha: torch.Tensor | float,
) -> torch.Tensor:
    """Eq. 3: maximise E[f_rew(s, μ(s)) + γ(1 − d̂₁)·V(s, f_trans(s, μ(s))) − α log π]."""
    return (alpha * log_prob - reward - gamma * (1.0 - imagined_terminated) * value).mean()


def action_penalty(pre_tanh: torch.Tensor, weight: float) -> torch.Tensor:
    """λ·E[u²] on a deterministic actor's pre-tanh output u (B, A): at |u| ≫ 1 tanh's gradient
    vanishes, and an actor pushed there by a consistent gradient sign cannot come back."""
    return weight * pre_tanh.pow(2).mean()


def entropy_temperature_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """SAC's automatic temperature: minimise E[−log α · (log π(a|s) + H̄)]."""
    return -(log_alpha * (log_prob.detach() + target_entropy)).mean()


def entropy_temperature_grad(log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """∂/∂log α of `entropy_temperature_loss`, which is linear in log α: −E[log π(a|s) + H̄]."""
    return -(log_prob.detach() + target_entropy).mean()


def greedy(target_values: torch.Tensor, online_values: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The bootstrap of a greedy policy over K discrete candidates: (value (B,), index (B,)) of
    max_k Q′(s₁, k) (DQN, Mnih et al. 2015), or of Q′(s₁, argmax_k Q(s₁, k)) when the online
    values are given (Double DQN, van Hasselt et al. 2016). target_values, online_values: (B, K)."""
    index = (online_values if online_values is not None else target_values).argmax(1)
    return target_values.gather(1, index[:, None]).squeeze(1), index


# ----- MBPO's probabilistic ensemble (Janner et al. 2019, after PETS: Chua et al. 2018) -----------
def gaussian_ensemble_nll(
    mean: torch.Tensor,  # (n, B, D) each member's predicted mean of [Δs, r]
    log_var: torch.Tensor,  # (n, B, D) its log-variance, already soft-bounded
    target: torch.Tensor,  # (n, B, D) or (B, D): the members' own targets
) -> torch.Tensor:
    """Σ_members mean_{B,D}[(μ − y)² · e^(−log σ²) + log σ²]: the Gaussian negative log-likelihood
    of PETS (Chua et al. 2018, Eq. 1) up to constants and a factor ½, as the MBPO port
    (Xingyu-Lin/mbpo_pytorch `EnsembleModel.loss`) sums it over members."""
    return (((mean - target).pow(2) * torch.exp(-log_var)).mean((1, 2)) + log_var.mean((1, 2))).sum()


def log_var_bound_penalty(max_log_var: torch.Tensor, min_log_var: torch.Tensor, weight: float = 0.01) -> torch.Tensor:
    """weight·(Σ max log σ² − Σ min log σ²): keeps the learned soft bounds of the log-variance
    tight (PETS appendix A.1; 0.01 in MBPO). Without it the bounds only ever widen."""
    return weight * (max_log_var.sum() - min_log_var.sum())


def soft_bound_log_var(log_var: torch.Tensor, max_log_var: torch.Tensor, min_log_var: torch.Tensor) -> torch.Tensor:
    """log σ² softly clamped into [min, max] (PETS appendix A.1):
    l ← max − softplus(max − l), then l ← min + softplus(l − min); smooth, so the bounds learn."""
    log_var = max_log_var - F.softplus(max_log_var - log_var)
    return min_log_var + F.softplus(log_var - min_log_var)
