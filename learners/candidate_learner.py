"""The DQN family on candidate-set tasks (RecSim, the paper's appendix C): DQN over (state, item)
pairs, AS-DQN and AS-DQN-Latent. Maths in `losses` (q_target, afterstate_target, greedy).

An observation is the user u (B, U) followed by K candidate items (B, K, d) (`TaskSpec.candidates`);
a replayed action is the chosen item's representation e_a (B, d). Every network scores all K
candidates of a state in one batched pass over (B·K) pairs.

  DQN (C.2, D.4):  Q(u, e) an MLP on [u, e] (128-64-1 in the paper's preset); π(s) = argmax_k Q(u, e_k);
                   y = r + γ(1 − d₁)·Q′(u₁, e′_{a′}), a′ greedy (Double DQN optional).
  AS-DQN (C.2):    Q(u, e) = f_rew(u, e) + γ·V(x̂), x̂ = f_trans(u, e) (or its latent z); V trained
                   with Eq. 2's TD loss, a′ greedy for that Q:
                   y = (1 − d₁)[f_rew(u₁, e′_{a′}) + γ·V′(x̂₂)].
                   The paper's C.2 writes π(s) = argmax f_rew + V(f_trans(s, a)) without γ; this
                   keeps the γ of Eq. 2 and 3, so that acting and the TD target use the same Q.

The acting module (`DQNScorer`, `AfterstateScorer`) is what env workers load, so an AS-DQN
worker gets the world model with V. Its ε (a buffer, set from the learner's update count) travels
with the weights, so every worker explores with the learner's current ε.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from afterstate_rl.envs import TaskSpec
from afterstate_rl.learners import losses
from afterstate_rl.learners.batch import Batch
from afterstate_rl.learners.config import AlgoConfig
from afterstate_rl.learners.layers import mlp
from afterstate_rl.learners.optim import adam, polyak
from afterstate_rl.learners.world_model import WorldModel

Metrics = dict[str, torch.Tensor]


def split(obs: torch.Tensor, candidates: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """(user (B, U), items (B, K, d)) of flat observations (B, U + K·d)."""
    k, d = candidates
    return obs[:, : obs.shape[1] - k * d], obs[:, obs.shape[1] - k * d :].reshape(len(obs), k, d)


def pairs(user: torch.Tensor, items: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each user repeated per candidate: (B·K, U) users and (B·K, d) items."""
    b, k, d = items.shape
    return user.repeat_interleave(k, 0), items.reshape(b * k, d)


def candidate_layout(obs_shape: tuple[int, ...], task: TaskSpec) -> tuple[int, int, int]:
    """(U, K, d) of a candidate task, or ValueError for a task without candidate sets."""
    if task.candidates is None or len(obs_shape) != 1:
        raise ValueError(f"the DQN family (dqn, as-dqn) needs a task whose observations end with candidate actions "
                         f"(RecSim, afterstate_rl/RecSim-v0); task {task.task_id} has none")
    k, d = task.candidates
    return obs_shape[0] - k * d, k, d


class CandidateWorldModel(nn.Module):
    """f_trans(u, e) ≈ u₁ and f_rew(u, e) ≈ r on (user, item) pairs: the MuJoCo tasks' WorldModel
    (appendix D.2, MSE on normalised targets) with the item as its action. `loss` takes replay
    rows as the ModelLearner gives them and keeps only the user part of s and s₁ (the next
    candidates are drawn independently of the action: nothing to predict)."""

    def __init__(self, user_dim: int, item_dim: int, candidates: tuple[int, int], hidden: int, latent: int,
                 target: str = "delta") -> None:
        super().__init__()
        self.candidates = candidates
        self.core = WorldModel(user_dim, item_dim, hidden, latent, target=target)  # target: Δu or u₁ itself (D.2's form)

    def step(self, user: torch.Tensor, item: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.core.step(user, item)

    def latent(self, user: torch.Tensor, item: torch.Tensor) -> torch.Tensor:
        return self.core.latent(user, item)

    def latent_step(self, user: torch.Tensor, item: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.core.latent_step(user, item)

    def loss(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor,
             terminated: torch.Tensor | None = None) -> tuple[torch.Tensor, Metrics]:
        return self.core.loss(split(obs, self.candidates)[0], action, reward, split(next_obs, self.candidates)[0])


class DQNScorer(nn.Module):
    """Q(u, e) for every candidate: scores(obs (B, U + K·d)) -> (B, K)."""

    def __init__(self, user_dim: int, item_dim: int, candidates: tuple[int, int], hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.candidates = candidates
        self.q = mlp(user_dim + item_dim, hidden, 1)
        self.register_buffer("epsilon", torch.ones(()))

    def pair_values(self, user: torch.Tensor, item: torch.Tensor) -> torch.Tensor:
        """Q(u, e) of (N, U) users and (N, d) items, (N,)."""
        return self.q(torch.cat([user, item], 1)).squeeze(1)

    def scores(self, obs: torch.Tensor) -> torch.Tensor:
        user, items = split(obs, self.candidates)
        return self.pair_values(*pairs(user, items)).view(items.shape[:2])


class AfterstateScorer(nn.Module):
    """Q(u, e) = f_rew(u, e) + γ(1 − d̂)·V(x̂) for every candidate, x̂ = f_trans(u, e) as the
    critic input says: [u, û₁] (state-afterstate), û₁ (afterstate), [u, z] or z (latents)."""

    def __init__(self, config: AlgoConfig, user_dim: int, candidates: tuple[int, int], model: nn.Module, task: TaskSpec) -> None:
        super().__init__()
        self.candidates, self.gamma, self.termination = candidates, config.gamma, task.termination_fn
        self.critic_input = config.critic_input
        in_dim = {"state-afterstate": 2 * user_dim, "afterstate": user_dim, "state-latent": user_dim + config.model_latent,
                  "latent": config.model_latent}[config.critic_input]
        self.v = mlp(in_dim, config.hidden_sizes, 1)
        self.model = model
        self.register_buffer("epsilon", torch.ones(()))

    def value_input(self, user: torch.Tensor, next_user: torch.Tensor | None, latent: torch.Tensor | None) -> torch.Tensor:
        return {"state-afterstate": lambda: torch.cat([user, next_user], 1), "afterstate": lambda: next_user,
                "state-latent": lambda: torch.cat([user, latent], 1), "latent": lambda: latent}[self.critic_input]()

    def imagine(self, user: torch.Tensor, item: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(V's input at the afterstate of (u, e), f_rew(u, e) (N,), d̂ (N,)) for (N, U) users, (N, d) items."""
        if self.critic_input in ("state-latent", "latent"):
            next_user, reward, latent = self.model.latent_step(user, item)
        else:
            (next_user, reward), latent = self.model.step(user, item), None
        return self.value_input(user, next_user, latent), reward, self.termination(next_user).float()

    def pair_values(self, user: torch.Tensor, item: torch.Tensor) -> torch.Tensor:
        """Q(u, e) of (N, U) users and (N, d) items, (N,)."""
        x, reward, terminal = self.imagine(user, item)
        return reward + self.gamma * (1.0 - terminal) * self.v(x).squeeze(1)

    def scores(self, obs: torch.Tensor) -> torch.Tensor:
        user, items = split(obs, self.candidates)
        return self.pair_values(*pairs(user, items)).view(items.shape[:2])


class CandidatePolicy:
    """ε-greedy over the candidates of each observation. `act(obs (N, U + K·d))` -> (N,) indices;
    `deterministic=True` (evaluation, Table 4's eval ε = 0) is the greedy choice."""

    def __init__(self, scorer: nn.Module, device: torch.device) -> None:
        self.actor, self.device = scorer, device

    @torch.inference_mode()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        scores = self.actor.scores(torch.as_tensor(obs, dtype=torch.float32, device=self.device)).cpu()
        greedy = scores.argmax(1)
        if deterministic:
            return greedy.numpy()
        explore = torch.rand(len(greedy)) < float(self.actor.epsilon)  # torch's RNG, which checkpoints keep
        uniform = torch.randint(scores.shape[1], (len(greedy),))
        return torch.where(explore, uniform, greedy).numpy()

    def act_deterministic(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs, deterministic=True)


def make_scorer(config: AlgoConfig, obs_shape: tuple[int, ...], task: TaskSpec, model: nn.Module | None) -> nn.Module:
    user_dim, k, d = candidate_layout(obs_shape, task)
    if config.afterstate:
        return AfterstateScorer(config, user_dim, (k, d), model, task)
    return DQNScorer(user_dim, d, (k, d), config.hidden_sizes)


def make_candidate_policy(config: AlgoConfig, obs_shape: tuple[int, ...], task: TaskSpec, device: str | torch.device = "cpu",
                          model: nn.Module | None = None) -> CandidatePolicy:
    """An acting copy (env workers, evaluation), its world model a fresh one the weights overwrite."""
    if config.afterstate and model is None:
        model = make_candidate_model(config, obs_shape, task)
    return CandidatePolicy(make_scorer(config, obs_shape, task, model).to(device), torch.device(device))


def make_candidate_model(config: AlgoConfig, obs_shape: tuple[int, ...], task: TaskSpec) -> CandidateWorldModel:
    user_dim, k, d = candidate_layout(obs_shape, task)
    return CandidateWorldModel(user_dim, d, (k, d), config.model_hidden, config.model_latent, config.dynamics_target)


class CandidateLearner:
    """DQN or AS-DQN: one TD step per update on the value network (Q, or V of the afterstate),
    Polyak-averaged target, ε set from the update count; publishes the scorer as "actor".
    The same learner interface as PolicyLearner (update, weights, load_model, state_dict)."""

    publishes = "actor"

    def __init__(self, config: AlgoConfig, obs_shape: tuple[int, ...], task: TaskSpec, model: nn.Module | None,
                 device: str | torch.device = "cpu") -> None:
        self.config, self.device = config, torch.device(device)
        self.policy = make_candidate_policy(config, obs_shape, task, self.device, model)
        self.scorer = self.policy.actor
        self.net: nn.Module = self.scorer.v if config.afterstate else self.scorer.q
        self.target_net = copy.deepcopy(self.net).requires_grad_(False)
        self.opt = adam(self.net.parameters(), config.critic_lr)
        self.needs: tuple[str, ...] = ("model",) if config.learned_models else ()
        self.updates = 0
        self._set_epsilon()

    @property
    def model(self) -> nn.Module | None:
        return getattr(self.scorer, "model", None)

    def epsilon(self, updates: int) -> float:
        c = self.config
        return max(c.epsilon_final, c.epsilon_start - (c.epsilon_start - c.epsilon_final) * updates / c.epsilon_decay_updates)

    def _set_epsilon(self) -> None:
        self.scorer.epsilon.fill_(self.epsilon(self.updates))

    @torch.no_grad()
    def td_target(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(y (B,), Q (B, K) of the online network at s₁'s candidates): the DQN target, or Eq. 2's
        with the greedy a′ for AS-DQN. Each (s₁, candidate) pair is imagined once, and the online
        and target V (or Q) both read that afterstate."""
        c, scorer = self.config, self.scorer
        user, items = split(batch.next_obs, scorer.candidates)
        flat_user, flat_items = pairs(user, items)
        shape = items.shape[:2]
        if not c.afterstate:
            x = torch.cat([flat_user, flat_items], 1)
            target_q, online_q = self.target_net(x).view(shape), self.net(x).view(shape)
            next_q, _ = losses.greedy(target_q, online_q if c.double_q else None)
            return losses.q_target(batch.reward, batch.terminated, next_q, 0.0, c.gamma, 0.0), online_q
        x, reward, terminal = scorer.imagine(flat_user, flat_items)
        reward, alive = reward.view(shape), (1.0 - terminal).view(shape)
        target_value, online_value = alive * self.target_net(x).view(shape), alive * self.net(x).view(shape)
        target_q, online_q = reward + c.gamma * target_value, reward + c.gamma * online_value
        _, index = losses.greedy(target_q, online_q if c.double_q else None)
        pick = index[:, None]
        # target_value already holds (1 − d̂₂)·V′(x̂₂): imagined termination is passed as 0
        y = losses.afterstate_target(batch.terminated, reward.gather(1, pick).squeeze(1), target_value.gather(1, pick).squeeze(1),
                                     0.0, 0.0, c.gamma, 0.0)
        return y, online_q

    def predicted(self, batch: Batch) -> torch.Tensor:
        """The trained network on replayed transitions, (1, B): Q(u, e_a), or V at the real afterstate."""
        user, next_user = split(batch.obs, self.scorer.candidates)[0], split(batch.next_obs, self.scorer.candidates)[0]
        if not self.config.afterstate:
            return self.scorer.pair_values(user, batch.action)[None]
        latent = None
        if self.scorer.critic_input in ("state-latent", "latent"):
            with torch.no_grad():
                latent = self.model.latent(user, batch.action)
        return self.scorer.v(self.scorer.value_input(user, next_user, latent)).T

    def update(self, batch: Batch) -> Metrics:
        batch = batch.to(self.device)
        target, next_q = self.td_target(batch)
        loss = losses.critic_loss(self.predicted(batch), target)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        polyak(self.target_net, self.net, self.config.tau)
        self.updates += 1
        self._set_epsilon()
        # Fig. 7 (right): how far the values tell the candidates apart at decision time (the s₁ of the batch)
        return {"critic_loss": loss.detach(), "q_std": next_q.std(1).mean(), "epsilon": self.scorer.epsilon.clone()}

    # ----- weights and state -----------------------------------------------------------------
    def weights(self) -> dict:
        """What env workers load: the scorer (Q, or V with the world model), with ε."""
        return self.scorer.state_dict()

    def load_model(self, state: dict) -> None:
        self.model.load_state_dict(state)

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.scorer, "critic_target": self.target_net}

    def state_dict(self) -> dict:
        state: dict = {name: m.state_dict() for name, m in self.modules().items()}
        state["critic_opt"] = self.opt.state_dict()
        state["counters"] = {"policy_updates": self.updates}
        return state

    def load_state_dict(self, state: dict) -> None:
        for name, m in self.modules().items():
            m.load_state_dict(state[name])
        self.opt.load_state_dict(state["critic_opt"])
        self.updates = int(state["counters"]["policy_updates"])
