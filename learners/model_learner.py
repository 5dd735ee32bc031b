"""The model learner: f_trans and f_rew (and what else a world model predicts) trained on replay.

One object with its own state, used as it is by the local runtime and wrapped by a Ray actor.
"""

from __future__ import annotations

import torch
from torch import nn

from afterstate_rl.learners.batch import Batch
from afterstate_rl.learners.optim import adam, fp32_precision

Metrics = dict[str, torch.Tensor]


class ModelLearner:
    """MSE (or the cVAE's BCE + KL) steps of a learned world model; publishes its weights as "model".

    `model` is any module with `loss(obs, action, reward, next_obs, terminated) -> (loss,
    metrics)`: the vector-task WorldModel (whose termination classifier, if any, learns from the
    replayed flags) or PaintGym's PaintWorldModel.
    """

    publishes = "model"
    needs: tuple[str, ...] = ()

    def __init__(self, model: nn.Module, lr: float, device: str | torch.device = "cpu", precision: str = "ieee") -> None:
        self.model, self.device, self.precision = model, torch.device(device), precision
        self.opt = adam(model.parameters(), lr)
        self.updates = 0

    def update(self, batch: Batch) -> Metrics:
        """One gradient step on `batch` (moved to this learner's device)."""
        b = batch.to(self.device)
        with fp32_precision(self.precision):  # AlgoConfig.fp32_precision
            loss, metrics = self.model.loss(b.obs, b.action, b.reward, b.next_obs, b.terminated)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
        self.updates += 1
        return metrics

    def weights(self) -> dict:
        """What consumers (the policy learner) load: the model's state dict."""
        return self.model.state_dict()

    def state_dict(self) -> dict:
        return {"model": self.model.state_dict(), "model_opt": self.opt.state_dict(), "counters": {"model_updates": self.updates}}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.opt.load_state_dict(state["model_opt"])
        self.updates = int(state["counters"]["model_updates"])
