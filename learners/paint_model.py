"""The learned PaintGym world model: a conditional VAE of the next canvas (paper appendix D.3).

State planes (B, 7, H, W): canvas C, target I, step plane (envs.paint.observation_planes).

- Posterior q(z | C, C₁, a): conv encoder over the two canvases, joined with the stroke
  parameters a, to the mean and log-variance of z (`latent` dims).
- Decoder p(C₁ | z, a, C). What a stroke covers and its colour do not depend on the canvas it
  lands on, so the decoder sees only (z, a) and composites onto C with the renderer's own rule,
  Ĉ₁ = C·(1 − A) + A·k. Two decoders (`model_maps`):
  "stroke" (default): an MLP from (z, a) to an 8×-downsampled feature map and to each stroke's
    colour k (3 sigmoids per stroke); three 3×3 convolutions, each followed by a 2× pixel
    shuffle, grow the map to one opacity A per stroke (sigmoids) at full resolution. The strokes
    of a step are composited in order, as the env paints them. No convolution runs at full
    resolution and nothing of the canvas passes through a layer.
  "full" (the first decoder, kept as the reference for benchmarks/paint/model.py): a Linear
    from (z, a) to the 8×-downsampled map, a convolution and three nearest-upsampling
    convolutions (64, 32, 16, 8 channels), then a 3×3 convolution that also sees C, to an
    opacity map A and a per-pixel colour map k.
  "mlp": the paper's own cVAE (D.3), a model of its own (`PaperPaintWorldModel`, below): an MLP
    decodes every pixel of C₁, the renderer's rule is not assumed.
- Prediction (imagination) decodes the prior mean z = 0, so f_trans is deterministic and
  differentiable in a. The target plane is copied, the step plane advances one step.
- Loss (`objective`), each term summed over pixels and averaged over the batch:
  "hybrid" (default): the ELBO plus the reconstruction of the prediction itself,
    BCE(Ĉ₁(z = 0), C₁), with equal weights. This is Sohn et al. (2015)'s hybrid objective
    (Sec. 4.3) in its deterministic form: its second term trains the decoder through the
    pipeline used at test time, here the prior mean z = 0 that imagination decodes. The reason
    is the one they give: the recognition network q sees C₁, which prediction never has, and a
    decoder trained on q's samples alone predicts badly from the prior. Measured
    (benchmarks/paint/model.py): with the ELBO alone z carries ~16 nats of the stroke, and the
    z = 0 prediction's held-out error stops falling at half the no-change error, while the
    posterior's reconstruction keeps improving; the hybrid objective halves that error.
  "elbo": BCE(Ĉ₁(z ~ q), C₁) + β·KL(q ‖ N(0, I)) alone, the earlier objective.
- f_rew (`reward_model`):
  "exact" (default): the task's reward of the predicted canvas (exact L2, or the current WGAN
    discriminator's). The reward is a known function of (C, C₁, I), so only the dynamics are
    learned, and f_rew is wrong exactly where f_trans is.
  "learned" (the paper's, appendix D.3): a network with the critic's architecture (Learning to
    Paint's; the conv encoder `encoder` over the state planes, the stroke appended after it)
    regresses the replayed reward, MSE, in the same step as the ELBO. Its parameters are its own,
    so under Adam the two terms' scales do not trade off.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from afterstate_rl.envs.paint import STROKE_DIM, next_planes, planes_transition_reward
from afterstate_rl.learners.optim import evaluating


MAPS = ("stroke", "full")  # the compositing decoders (module docstring); "mlp" is PaperPaintWorldModel
OBJECTIVES = ("hybrid", "elbo")  # the losses (module docstring)


class PaintWorldModel(nn.Module):
    def __init__(self, obs_shape: tuple[int, ...], act_dim: int, episode_steps: int | None, latent: int = 32,
                 width: int = 32, kl_weight: float = 1.0, transition_reward=None, maps_at: str = "stroke",
                 reward_net: nn.Module | None = None, objective: str = "hybrid") -> None:
        super().__init__()
        channels, size, _ = obs_shape
        if channels != 7 or size % 8:
            raise ValueError(f"PaintWorldModel needs PaintGym planes (7, S, S) with S a multiple of 8, got {obs_shape}")
        if episode_steps is None:
            raise ValueError("PaintWorldModel needs the task's episode length (TaskSpec.episode_steps)")
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
        self.episode_steps, self.objective = episode_steps, objective
        # (obs, next obs) -> reward: the exact L2 reward, or the task's learned one (PaintGym's WGAN)
        self.transition_reward = transition_reward or planes_transition_reward
        # (obs, action) -> (1, B): the learned f_rew of reward_model="learned", else None
        self.reward_net = reward_net
        self.latent_dim, self.kl_weight, self.cells = latent, kl_weight, size // 8
        self.posterior = nn.Sequential(
            nn.Conv2d(6, width, 4, 2, 1), nn.ReLU(), nn.Conv2d(width, 2 * width, 4, 2, 1), nn.ReLU(),
            nn.Conv2d(2 * width, 2 * width, 4, 2, 1), nn.ReLU(), nn.Flatten())
        self.posterior_head = nn.Linear(2 * width * self.cells**2 + act_dim, 2 * latent)
        if maps_at not in MAPS:
            raise ValueError(f"maps_at must be one of {', '.join(MAPS)}, got {maps_at!r}")
        self.maps_at = maps_at
        cells_features = 2 * width * self.cells**2
        if maps_at == "stroke":
            self.stroke_in = nn.Sequential(nn.Linear(latent + act_dim, 512), nn.ReLU())
            self.strokes = act_dim // STROKE_DIM
            if act_dim != self.strokes * STROKE_DIM:
                raise ValueError(f"the stroke decoder needs whole strokes of {STROKE_DIM} values, got act_dim {act_dim}")
            self.stroke_colour = nn.Linear(512, 3 * self.strokes)
            self.decoder_in = nn.Linear(512, cells_features)
            # Each 3×3 convolution makes 4× the channels a 2× pixel shuffle folds into space.
            self.decoder = nn.Sequential(
                nn.ReLU(), nn.Conv2d(2 * width, 4 * width, 3, 1, 1), nn.PixelShuffle(2), nn.ReLU(),   # width @ S/4
                nn.Conv2d(width, 2 * width, 3, 1, 1), nn.PixelShuffle(2), nn.ReLU(),                 # width/2 @ S/2
                nn.Conv2d(width // 2, 4 * self.strokes, 3, 1, 1), nn.PixelShuffle(2))                 # strokes @ S: A's logits
            return
        # "full": channels halve as the resolution doubles.
        self.decoder_in = nn.Linear(latent + act_dim, cells_features)
        self.decoder = nn.Sequential(
            nn.ReLU(), nn.Conv2d(2 * width, 2 * width, 3, 1, 1), nn.ReLU(),
            nn.Upsample(scale_factor=2), nn.Conv2d(2 * width, width, 3, 1, 1), nn.ReLU(),
            nn.Upsample(scale_factor=2), nn.Conv2d(width, width // 2, 3, 1, 1), nn.ReLU(),
            nn.Upsample(scale_factor=2), nn.Conv2d(width // 2, width // 4, 3, 1, 1), nn.ReLU())
        self.output = nn.Conv2d(width // 4 + 3, 4, 3, 1, 1)  # opacity logit and colour logits, also seeing C

    def _decode(self, z: torch.Tensor, canvas: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Ĉ₁ = C·(1 − A) + A·k (B, 3, S, S) from z (B, latent), C (B, 3, S, S) and a (B, act_dim)."""
        batch = z.shape[0]
        if self.maps_at == "stroke":
            hidden = self.stroke_in(torch.cat([z, action], -1))
            opacity = torch.sigmoid(self.decoder(self.decoder_in(hidden).view(batch, -1, self.cells, self.cells))).to(canvas.dtype)
            colour = torch.sigmoid(self.stroke_colour(hidden)).to(canvas.dtype)[:, :, None, None]
            for k in range(self.strokes):
                canvas = torch.lerp(canvas, colour[:, 3 * k : 3 * k + 3], opacity[:, k : k + 1])
            return canvas
        hidden = self.decoder_in(torch.cat([z, action], -1)).view(batch, -1, self.cells, self.cells)
        maps = self.output(torch.cat([self.decoder(hidden), canvas], 1))
        opacity, colour = torch.sigmoid(maps[:, :1]), torch.sigmoid(maps[:, 1:])
        return canvas * (1 - opacity) + opacity * colour

    def decode(self, z: torch.Tensor, canvas: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The next canvas Ĉ₁ decoded from a latent z of one's choosing (the posterior mean, say):
        what `next_obs` computes at z = 0."""
        return self._decode(z, canvas, action)

    def _next_planes(self, obs: torch.Tensor, canvas: torch.Tensor) -> torch.Tensor:
        return next_planes(obs, canvas, self.episode_steps)

    def next_obs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        z = obs.new_zeros(obs.shape[0], self.latent_dim)
        return self._next_planes(obs, self._decode(z, obs[:, :3], action))

    def step(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        next_obs = self.next_obs(obs, action)
        if self.reward_net is not None:
            return next_obs, self.reward_net(obs, action)[0]
        return next_obs, self.transition_reward(obs, next_obs)

    def loss(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor,
             terminated: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        canvas, next_canvas = obs[:, :3], next_obs[:, :3]
        mean, log_var = self.posterior_params(canvas, next_canvas, action)
        z = mean + torch.randn_like(mean) * (0.5 * log_var).exp()
        batch = obs.shape[0]
        kl = self.kl_to_prior(mean, log_var)
        if self.objective == "hybrid":  # the posterior sample and the prediction (z = 0, what imagination decodes) in one pass
            decoded = self._decode(torch.cat([z, torch.zeros_like(z)]), canvas.repeat(2, 1, 1, 1), action.repeat(2, 1))
            reconstructed, predicted = decoded[:batch], decoded[batch:]
            prediction_loss = self._bce(predicted, next_canvas)
        else:
            reconstructed, prediction_loss = self._decode(z, canvas, action), None
            with torch.no_grad():
                predicted = self._decode(torch.zeros_like(z), canvas, action)
        reconstruction = self._bce(reconstructed, next_canvas)
        loss = reconstruction + self.kl_weight * kl
        metrics = {"dynamics_loss": reconstruction.detach(), "kl": kl.detach()}
        if prediction_loss is not None:
            loss = loss + prediction_loss
            metrics["prediction_loss"] = prediction_loss.detach()
        return self._with_reward_loss(loss, metrics, predicted, next_canvas, obs, action, reward)

    def _with_reward_loss(self, loss: torch.Tensor, metrics: dict[str, torch.Tensor], predicted: torch.Tensor, next_canvas: torch.Tensor,
                          obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The loss's common end: the prediction's canvas MSE (a metric) and the learned f_rew's MSE, if any."""
        metrics["canvas_mse"] = (predicted.detach() - next_canvas).pow(2).mean()
        if self.reward_net is not None:
            reward_loss = F.mse_loss(self.reward_net(obs, action)[0], reward)
            metrics["reward_loss"] = reward_loss.detach()
            loss = loss + reward_loss
        return loss, metrics

    def posterior_params(self, canvas: torch.Tensor, next_canvas: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q(z | C, C₁, a): its mean and log-variance (B, latent), the log-variance clamped to [−10, 10]."""
        stats = self.posterior_head(torch.cat([self.posterior(torch.cat([canvas, next_canvas], 1)), action], -1))
        mean, log_var = stats.chunk(2, -1)
        return mean, log_var.clamp(-10.0, 10.0)

    @staticmethod
    def kl_to_prior(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
        """KL(q ‖ N(0, I)) in nats, summed over z and averaged over the batch."""
        return 0.5 * (mean.pow(2) + log_var.exp() - 1.0 - log_var).sum() / mean.shape[0]

    @staticmethod
    def _bce(predicted: torch.Tensor, canvas: torch.Tensor) -> torch.Tensor:
        """BCE(Ĉ₁, C₁) summed over pixels, averaged over the batch."""
        return F.binary_cross_entropy(predicted.clamp(1e-6, 1 - 1e-6), canvas, reduction="sum") / canvas.shape[0]


def _mlp(*sizes: int) -> nn.Sequential:
    """Linear layers, each but the last followed by BatchNorm1d and ReLU (D.3's `MLP` blocks)."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(fan_in, fan_out))
        if i < len(sizes) - 2:
            layers += [nn.BatchNorm1d(fan_out), nn.ReLU()]
    return nn.Sequential(*layers)


class PaperPaintWorldModel(PaintWorldModel):
    """The cVAE of the paper's appendix D.3, layer for layer (`model_maps: mlp`).

    The paper's text (D, PaintGym): the model takes the canvas C and the stroke a and
    reconstructs the next canvas C₁; generation loss plus KL. Its listing, for a canvas of S×S:
    - encoder over C (3 channels): Conv 5×5 16, Conv 5×5 32, max-pool 2, Conv 3×3 64, Conv 3×3 64,
      max-pool 2 (each convolution followed by BatchNorm and ReLU), then an MLP to 256 and 128
      (BatchNorm, ReLU): 128 features of the canvas;
    - the stroke embedding: one Linear from a (5 strokes × 13 = 65 values) to 32;
    - q(z | C, a): two MLPs from the 160 joined features through 64 (BatchNorm, ReLU) to the mean
      and the log-variance of z (32);
    - decoder: an MLP from (z, stroke embedding), 64 → 64 → 128 → 256 (BatchNorm, ReLU each) →
      3·S·S, and a sigmoid: every pixel of C₁. The canvas reaches C₁ only through z; nothing of
      the renderer is assumed.
    - loss: BCE(Ĉ₁(z ~ q), C₁) + KL(q ‖ N(0, I)) ("elbo"); "hybrid" adds the BCE of the prediction.
    Prediction decodes the posterior mean, q's inputs (C, a) being known when imagining; so f_trans
    is deterministic and differentiable in a. BatchNorm uses batch statistics in the loss and its
    running statistics when predicting (the policy learner imagines under `optim.evaluating`).
    Not built: the listing's `a2img_encoder` (1×1 convolutions over 67 planes at half resolution
    to 32 features), whose input the listing does not name and whose output the decoder's 64
    inputs (z and one 32-wide condition) leave no room for.
    """

    def __init__(self, obs_shape: tuple[int, ...], act_dim: int, episode_steps: int | None, latent: int = 32,
                 kl_weight: float = 1.0, transition_reward=None, reward_net: nn.Module | None = None,
                 objective: str = "elbo") -> None:
        nn.Module.__init__(self)
        channels, size, _ = obs_shape
        if channels != 7 or size < 20:
            raise ValueError(f"PaperPaintWorldModel needs PaintGym planes (7, S, S) with S >= 20, got {obs_shape}")
        if episode_steps is None:
            raise ValueError("PaperPaintWorldModel needs the task's episode length (TaskSpec.episode_steps)")
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
        self.episode_steps, self.objective, self.maps_at = episode_steps, objective, "mlp"
        self.transition_reward = transition_reward or planes_transition_reward
        self.reward_net, self.latent_dim, self.kl_weight, self.size = reward_net, latent, kl_weight, size

        def conv(fan_in: int, fan_out: int, kernel: int) -> list[nn.Module]:
            return [nn.Conv2d(fan_in, fan_out, kernel), nn.BatchNorm2d(fan_out), nn.ReLU()]

        self.encoder = nn.Sequential(*conv(3, 16, 5), *conv(16, 32, 5), nn.MaxPool2d(2), *conv(32, 64, 3), *conv(64, 64, 3),
                                     nn.MaxPool2d(2), nn.Flatten())
        cells = ((size - 8) // 2 - 4) // 2
        self.encoder_mlp = nn.Sequential(_mlp(64 * cells * cells, 256, 128), nn.BatchNorm1d(128), nn.ReLU())
        self.stroke_embedding = nn.Linear(act_dim, 32)
        self.posterior_mean, self.posterior_log_var = _mlp(128 + 32, 64, latent), _mlp(128 + 32, 64, latent)
        self.decoder = nn.Sequential(_mlp(latent + 32, 64, 128, 256, 3 * size * size), nn.Sigmoid())

    def posterior_params(self, canvas: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q(z | C, a): its mean and log-variance (B, latent), the log-variance clamped to [−10, 10]."""
        joined = torch.cat([self.encoder_mlp(self.encoder(canvas)), self.stroke_embedding(action)], -1)
        return self.posterior_mean(joined), self.posterior_log_var(joined).clamp(-10.0, 10.0)

    def _decode(self, z: torch.Tensor, canvas: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Ĉ₁ (B, 3, S, S) from z (B, latent) and a (B, act_dim); the canvas is not read (it is in z)."""
        pixels = self.decoder(torch.cat([z, self.stroke_embedding(action)], -1))
        return pixels.view(-1, 3, self.size, self.size).to(canvas.dtype).contiguous(memory_format=torch.channels_last)

    def next_obs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        with evaluating(self):
            mean, _ = self.posterior_params(obs[:, :3], action)
            return self._next_planes(obs, self._decode(mean, obs[:, :3], action))

    def loss(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor,
             terminated: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        canvas, next_canvas = obs[:, :3], next_obs[:, :3]
        mean, log_var = self.posterior_params(canvas, action)
        z = mean + torch.randn_like(mean) * (0.5 * log_var).exp()
        batch, kl = obs.shape[0], self.kl_to_prior(mean, log_var)
        if self.objective == "hybrid":  # the posterior sample and the prediction (its mean) in one pass
            decoded = self._decode(torch.cat([z, mean]), canvas, action.repeat(2, 1))
            reconstructed, predicted = decoded[:batch], decoded[batch:]
        else:
            reconstructed, predicted = self._decode(z, canvas, action), None
        reconstruction = self._bce(reconstructed, next_canvas)
        loss = reconstruction + self.kl_weight * kl
        metrics = {"dynamics_loss": reconstruction.detach(), "kl": kl.detach()}
        if predicted is not None:
            prediction_loss = self._bce(predicted, next_canvas)
            loss = loss + prediction_loss
            metrics["prediction_loss"] = prediction_loss.detach()
        else:
            with torch.no_grad():
                predicted = self.next_obs(obs, action)[:, :3]
        return self._with_reward_loss(loss, metrics, predicted, next_canvas, obs, action, reward)
