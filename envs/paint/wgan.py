"""PaintGym's WGAN-GP reward (Huang et al. 2019): r_t = D(C_{t+1}, I) − D(C_t, I).

D is a critic on (canvas, target) pairs, trained alongside the agent with the WGAN-GP loss
(Gulrajani et al. 2017): real pairs are (I, I), fake pairs are (C, I) for canvases the agent
painted, so D scores how much a canvas looks like its target; λ = 10 weighs the gradient
penalty on random interpolates. Rewards are read from a Polyak-averaged target copy of D
(`target_tau`, Learning to Paint's τ 1e-3; 1.0 reads the online D). The owner of the training
loop calls `update` (the local runtime does, through the task kind's `learned_reward()`, once
per agent update; on the Ray runtime the learner that owns it, the model learner where there is
one, once per update of its own, and publishes the target D to the env workers and the policy
learner), with the replay batch's next canvases; the env and the learners' imagined steps read
rewards from the same object.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

GP_WEIGHT = 10.0


class Discriminator(nn.Module):
    """(canvas, target) (B, 3, S, S) each, floats in [0, 1] -> score (B,). S a multiple of 16."""

    def __init__(self, width: int = 32) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = 6
        for cout in (width, 2 * width, 2 * width, 4 * width):
            layers += [nn.Conv2d(cin, cout, 4, 2, 1), nn.LeakyReLU(0.2)]
            cin = cout
        self.features = nn.Sequential(*layers)
        self.head = nn.Linear(cin, 1)

    def forward(self, canvas: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(torch.cat([canvas, target], 1)).mean((2, 3))).squeeze(-1)


class WGANReward:
    """The discriminator, its optimiser, its target copy, and the reward the target defines."""

    def __init__(self, device: str | torch.device = "cpu", lr: float = 3e-4, target_tau: float = 1e-3) -> None:
        if not 0 < target_tau <= 1:
            raise ValueError(f"wgan_target_tau={target_tau!r} must be in (0, 1] (1: rewards from the online discriminator)")
        self.discriminator = Discriminator().to(device)
        self.target = copy.deepcopy(self.discriminator).requires_grad_(False)
        self.target_tau = target_tau
        self.optimizer = torch.optim.Adam(self.discriminator.parameters(), lr=lr, betas=(0.5, 0.999))
        self.updates = 0

    def reward(self, canvas: torch.Tensor, next_canvas: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """D'(C₁, I) − D'(C, I) with the target D', (B,); differentiable in the canvases (for
        imagined steps), while no weights take a gradient from it."""
        return self.target(next_canvas, target) - self.target(canvas, target)

    def update(self, fake: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """One WGAN-GP step: fake canvases (B, 3, S, S) against their targets as the real ones."""
        real = target
        mix = torch.rand(real.shape[0], 1, 1, 1, device=real.device)
        between = (mix * real + (1 - mix) * fake).requires_grad_(True)
        score = self.discriminator(between, target)
        grad = torch.autograd.grad(score.sum(), between, create_graph=True)[0]
        penalty = (grad.flatten(1).norm(dim=1) - 1).pow(2).mean()
        distance = self.discriminator(real, target).mean() - self.discriminator(fake.detach(), target).mean()
        loss = -distance + GP_WEIGHT * penalty
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():  # D' ← τ·D + (1 − τ)·D'
            for online, averaged in zip(self.discriminator.parameters(), self.target.parameters()):
                averaged.lerp_(online, self.target_tau)
        self.updates += 1
        return {"wgan_distance": distance.detach(), "wgan_penalty": penalty.detach()}

    def target_weights(self) -> dict:
        """What env workers load to pay rewards: the target discriminator's state dict."""
        return self.target.state_dict()

    def load_target_weights(self, state: dict) -> None:
        self.target.load_state_dict(state)

    def state_dict(self) -> dict:
        return {"discriminator": self.discriminator.state_dict(), "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        self.discriminator.load_state_dict(state["discriminator"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])
