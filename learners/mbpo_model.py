"""MBPO's world model: a probabilistic ensemble of Gaussian dynamics-and-reward networks.

After Janner et al. 2019 ("When to Trust Your Model", appendix C) and its PyTorch port
(Xingyu-Lin/mbpo_pytorch): n = 7 members, each an MLP of 4 hidden layers of 200 units with
Swish (SiLU), predicting the mean and log-variance of [Δs, r] (Δs = s₁ − s) from [s, a]; the
log-variance is softly clamped between learned bounds (PETS, Chua et al. 2018, appendix A.1).
Every layer is one batched matmul over all members (`EnsembleLinear`), never a loop over models.

Inputs are normalised by a scaler fitted to each training set (the port's StandardScaler);
targets are in raw units, as in the original. Training (`EnsembleLearner.fit`) is the original's:
Gaussian NLL on each member's own shuffled batches, a held-out split (20%, at most 5000 rows),
early stopping when no member improves its held-out MSE by more than 1% for 5 epochs, and the
5 members with the lowest held-out MSE become the elites. `sample` draws one elite per row and a
Gaussian sample from it (TS1); `step` is the elites' mean, the deterministic, differentiable
world model the afterstate critic of MBPO + AS imagines with.

Shapes: obs (B, obs_dim), action (B, act_dim) in [-1, 1], reward (B,); n members, E elites.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from afterstate_rl.learners import losses
from afterstate_rl.learners.networks import EnsembleLinear

# The port's per-layer L2 weight decay (input layer ... output layer), 0.5·λ·Σw² added to the NLL.
WEIGHT_DECAYS = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)
PREDICT_CHUNK = 8192  # rows per forward when imagining: bounds activation memory to n·8192·hidden floats


class GaussianEnsemble(nn.Module):
    """n Gaussian networks [s, a] -> N(μ, σ²) over [Δs, r], evaluated together.

    `elite_idx` (E,) and `holdout_mse` (n,) are buffers, so they travel with the weights.
    """

    def __init__(self, obs_dim: int, act_dim: int, members: int = 7, elites: int = 5, hidden: int = 200, layers: int = 4) -> None:
        super().__init__()
        if not 1 <= elites <= members:
            raise ValueError(f"elites={elites} must be in [1, members={members}]")
        self.obs_dim, self.act_dim, self.members, self.num_elites = obs_dim, act_dim, members, elites
        self.out_dim = obs_dim + 1
        dims = (obs_dim + act_dim, *([hidden] * layers))
        self.hidden_layers = nn.ModuleList(EnsembleLinear(members, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.head = EnsembleLinear(members, hidden, 2 * self.out_dim)
        # Learned soft bounds of log σ², initialised as the port: max 0.5, min −10.
        self.max_log_var = nn.Parameter(torch.full((1, 1, self.out_dim), 0.5))
        self.min_log_var = nn.Parameter(torch.full((1, 1, self.out_dim), -10.0))
        self.register_buffer("input_mean", torch.zeros(obs_dim + act_dim))
        self.register_buffer("input_std", torch.ones(obs_dim + act_dim))
        self.register_buffer("elite_idx", torch.arange(elites))
        self.register_buffer("holdout_mse", torch.full((members,), math.inf))

    # ----- the networks --------------------------------------------------------------------
    def layers(self) -> list[EnsembleLinear]:
        return [*self.hidden_layers, self.head]

    @torch.no_grad()
    def fit_scaler(self, inputs: torch.Tensor) -> None:
        """Fit the input normaliser to training inputs (N, obs_dim + act_dim); std floored at 1e-12 as the port."""
        self.input_mean.copy_(inputs.mean(0))
        std = inputs.std(0, unbiased=False)
        self.input_std.copy_(torch.where(std < 1e-12, torch.ones_like(std), std))

    def inputs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """[s, a] normalised, (B, obs_dim + act_dim)."""
        return (torch.cat([obs, action], -1) - self.input_mean) / self.input_std

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised inputs (B, in) shared by the members, or (m, B, in) one batch per member ->
        (mean, log σ²), each (m, B, obs_dim + 1) over [Δs, r]; m = n, or the members indexed by
        `members` (m,) (one batched matmul per layer either way)."""
        layers = self.layers()
        count = self.members if members is None else len(members)
        if x.dim() == 2:
            x = x.expand(count, *x.shape)
        for i, layer in enumerate(layers):
            weight, bias = (layer.weight, layer.bias) if members is None else (layer.weight[members], layer.bias[members])
            x = torch.baddbmm(bias, x, weight)
            if i < len(layers) - 1:
                x = F.silu(x)  # Swish
        mean, log_var = x.chunk(2, dim=-1)
        return mean, losses.soft_bound_log_var(log_var, self.max_log_var, self.min_log_var)

    def decay_loss(self) -> torch.Tensor:
        """Σ_layers 0.5·λ_l·Σw² with the port's λ per layer (weights only, not biases)."""
        decays = WEIGHT_DECAYS if len(self.layers()) == len(WEIGHT_DECAYS) else (WEIGHT_DECAYS[-1],) * len(self.layers())
        return sum(0.5 * lam * layer.weight.pow(2).sum() for lam, layer in zip(decays, self.layers()))

    # ----- imagining -----------------------------------------------------------------------
    def step(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The elites' mean prediction: (next_obs (B, obs_dim), reward (B,)). Differentiable in
        obs and action: the world model of MBPO + AS's afterstate critic (Eq. 2 and 3)."""
        mean, _ = self(self.inputs(obs, action), self.elite_idx)
        mean = mean.mean(0)
        return obs + mean[:, : self.obs_dim], mean[:, self.obs_dim]

    @torch.no_grad()
    def sample(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """TS1: each row's prediction from one elite drawn uniformly, plus Gaussian noise of its
        σ: (next_obs (B, obs_dim), reward (B,)). All members run in one call per chunk of rows,
        as the port does; only the drawn elite's output is kept."""
        next_obs, reward = [], []
        for start in range(0, obs.shape[0], PREDICT_CHUNK):
            o, a = obs[start:start + PREDICT_CHUNK], action[start:start + PREDICT_CHUNK]
            mean, log_var = self(self.inputs(o, a))
            draw = mean + torch.randn_like(mean) * torch.exp(0.5 * log_var)  # (n, b, D)
            rows = torch.arange(o.shape[0], device=o.device)
            member = self.elite_idx[torch.randint(self.num_elites, (o.shape[0],), device=o.device)]
            chosen = draw[member, rows]  # (b, D)
            next_obs.append(o + chosen[:, : self.obs_dim])
            reward.append(chosen[:, self.obs_dim])
        return torch.cat(next_obs), torch.cat(reward)

    # ----- held-out error and elites -------------------------------------------------------
    @torch.no_grad()
    def member_mse(self, x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Each member's MSE of its mean on normalised inputs x (B, in) against target (B, D): (n,)."""
        mean, _ = self(x)
        return (mean - target).pow(2).mean((1, 2))

    @torch.no_grad()
    def select_elites(self, holdout_mse: torch.Tensor) -> torch.Tensor:
        """The `num_elites` members with the lowest held-out MSE (n,) become the elites; returns them (E,)."""
        self.holdout_mse.copy_(holdout_mse)
        self.elite_idx.copy_(torch.argsort(holdout_mse)[: self.num_elites])
        return self.elite_idx


class EnsembleLearner:
    """Trains a GaussianEnsemble on all real transitions, as MBPO does every `model_train_every` env steps."""

    def __init__(self, model: GaussianEnsemble, lr: float = 1e-3, batch_size: int = 256, holdout_ratio: float = 0.2,
                 max_holdout: int = 5000, patience: int = 5, min_improvement: float = 0.01, max_epochs: int | None = None) -> None:
        self.model, self.batch_size = model, batch_size
        self.holdout_ratio, self.max_holdout, self.patience, self.min_improvement = holdout_ratio, max_holdout, patience, min_improvement
        self.max_epochs = max_epochs
        self.opt = torch.optim.Adam(model.parameters(), lr=lr)
        self.fits = 0  # calls of `fit`
        self.updates = 0  # gradient steps

    def loss(self, x: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The training loss on member batches x (n, b, in), target (n, b, D), and its NLL part."""
        mean, log_var = self.model(x)
        nll = losses.gaussian_ensemble_nll(mean, log_var, target)
        total = nll + losses.log_var_bound_penalty(self.model.max_log_var, self.model.min_log_var) + self.model.decay_loss()
        return total, nll.detach()

    def fit(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor) -> dict[str, float]:
        """Train to early stopping on these N transitions (tensors on the model's device), then
        choose the elites. Returns metrics: model_nll (last epoch's mean train NLL per member),
        model_holdout_mse (the elites' mean), model_epochs, model_train_rows."""
        model, n = self.model, self.model.members
        inputs = torch.cat([obs, action], -1)
        targets = torch.cat([next_obs - obs, reward.unsqueeze(-1)], -1)
        rows = inputs.shape[0]
        holdout = min(int(rows * self.holdout_ratio), self.max_holdout)
        perm = torch.randperm(rows, device=inputs.device)
        train_in, train_out = inputs[perm[holdout:]], targets[perm[holdout:]]
        hold_in, hold_out = inputs[perm[:holdout]], targets[perm[:holdout]]
        if holdout == 0:  # too few rows to hold any out: judge on the training rows
            hold_in, hold_out = train_in, train_out
        model.fit_scaler(train_in)
        train_x = model.inputs(train_in[:, : model.obs_dim], train_in[:, model.obs_dim:])
        hold_x = model.inputs(hold_in[:, : model.obs_dim], hold_in[:, model.obs_dim:])
        best = torch.full((n,), 1e10, device=inputs.device)  # the port's initial best; inf would make the ratio nan
        since_update, epoch, nll_sum, batches = 0, 0, torch.zeros((), device=inputs.device), 0
        train_rows = train_x.shape[0]
        while True:
            order = torch.argsort(torch.rand(n, train_rows, device=inputs.device), dim=1)  # each member its own shuffle
            nll_sum, batches = torch.zeros((), device=inputs.device), 0
            for start in range(0, train_rows, self.batch_size):
                idx = order[:, start:start + self.batch_size]  # (n, b)
                loss, nll = self.loss(train_x[idx], train_out[idx])
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                self.opt.step()
                nll_sum, batches = nll_sum + nll, batches + 1
                self.updates += 1
            epoch += 1
            mse = model.member_mse(hold_x, hold_out)
            improved = (best - mse) / best > self.min_improvement
            best = torch.where(improved, mse, best)
            since_update = 0 if bool(improved.any()) else since_update + 1
            if since_update > self.patience or (self.max_epochs is not None and epoch >= self.max_epochs):
                break
        elites = model.select_elites(model.member_mse(hold_x, hold_out))
        self.fits += 1
        return {"model_nll": float(nll_sum) / max(batches, 1) / n, "model_holdout_mse": float(model.holdout_mse[elites].mean()),
                "model_epochs": float(epoch), "model_train_rows": float(train_rows)}

    def state_dict(self) -> dict:
        return {"ensemble": self.model.state_dict(), "ensemble_opt": self.opt.state_dict(),
                "ensemble_counters": {"fits": self.fits, "updates": self.updates}}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["ensemble"])
        self.opt.load_state_dict(state["ensemble_opt"])
        self.fits, self.updates = int(state["ensemble_counters"]["fits"]), int(state["ensemble_counters"]["updates"])
