"""SAC's, TD3's, DDPG's and DQN's own terms as the learners wire them, against numbers worked out
by hand: the entropy term and the twin-head minimum at α > 0, the head each actor ascends, the
temperature's direction, TD3's target smoothing and delayed actor, Polyak steps, and the (1 − d)
factors of the candidate-set learners on a task that terminates."""

import math

import numpy as np
import pytest
import torch
from torch import nn

from afterstate_rl.envs import TaskSpec, task_spec
from afterstate_rl.learners import AlgoConfig, Batch, losses, make_policy_learner
from afterstate_rl.learners.world_model import GroundTruthModel

GAMMA, ALPHA = 0.9, 0.4


class TwinCritic(nn.Module):
    """Q_1 = Σx + Σe + 1 and Q_2 = 2(Σx + Σe): head 2 is the lower one where the sum is below 1,
    head 1 above it, so min, max and 'head 1' all give different numbers."""

    def __init__(self) -> None:
        super().__init__()
        self.offset = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        total = x.sum(-1) + (extra.sum(-1) if extra is not None else 0.0) + self.offset
        return torch.stack([total + 1.0, 2.0 * total])


class FixedSampler:
    """π that always draws `action` with log-probability `log_prob`, whatever the state."""

    def __init__(self, action: list, log_prob: list) -> None:
        self.action, self.log_prob = torch.tensor(action), torch.tensor(log_prob)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.action[: len(obs)], self.log_prob[: len(obs)]

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.action[: len(obs)]


def learner(algo: str, obs_dim: int, act_dim: int, **changes):
    """A learner whose critics are TwinCritic and, for afterstate algorithms, whose models are
    exact: f_trans(s, a) = s + a, f_rew(s, a) = Σs − Σa²."""
    config = AlgoConfig(algo=algo, gamma=GAMMA, hidden_sizes=(8,), init_alpha=ALPHA, **changes)
    model = GroundTruthModel(lambda s, a: s + a, lambda s, a: s.sum(-1) - a.pow(2).sum(-1)) if config.afterstate else None
    agent = make_policy_learner(config, obs_dim, act_dim, task_spec("Pendulum-v1"), model=model)
    agent.critic, agent.target_critic = TwinCritic(), TwinCritic()
    return agent


def batch(next_obs, reward=None, terminated=None) -> Batch:
    next_obs = torch.tensor(next_obs)
    n = len(next_obs)
    return Batch(obs=torch.zeros_like(next_obs), action=torch.zeros(n, 1), next_obs=next_obs,
                 reward=torch.tensor(reward if reward is not None else [0.0] * n),
                 terminated=torch.tensor(terminated if terminated is not None else [0.0] * n))


# ----- the critics' targets --------------------------------------------------------------------
def test_sac_target_subtracts_the_entropy_term_from_the_lower_head():
    agent = learner("sac", 2, 1)
    agent.rule.actor = FixedSampler([[0.3], [0.5], [0.0]], [-1.5, 0.5, 9.0])
    y = agent.td_target(batch([[0.1, 0.2], [1.0, 2.0], [5.0, 5.0]], reward=[1.0, -1.0, 2.0], terminated=[0.0, 0.0, 1.0]))
    # Σ(s₁, a′) = 0.6: heads 1.6, 1.2 → min 1.2; y = 1 + 0.9·(1.2 − 0.4·(−1.5)) = 2.62.
    # Σ = 3.5: heads 4.5, 7 → min 4.5; y = −1 + 0.9·(4.5 − 0.4·0.5) = 2.87. Terminated: y = r = 2.
    assert y.tolist() == pytest.approx([2.62, 2.87, 2.0])


def test_as_sac_target_is_eq2_with_the_entropy_term_and_the_lower_head():
    agent = learner("as-sac", 2, 2)
    agent.rule.actor = FixedSampler([[0.3, -0.1], [0.5, 0.5], [0.0, 0.0]], [-1.0, 0.5, 9.0])
    y = agent.td_target(batch([[0.1, 0.2], [1.0, 1.0], [5.0, 5.0]], reward=[100.0, 100.0, 100.0], terminated=[0.0, 0.0, 1.0]))
    # f_rew(s₁, a′) = 0.3 − 0.1 = 0.2; x̂₂ = (0.4, 0.1); V′(s₁, x̂₂) heads over Σ = 0.8: 1.8, 1.6 → 1.6;
    #   y = 0.2 + 0.9·1.6 − 0.4·(−1) = 2.04.
    # f_rew = 2 − 0.5 = 1.5; x̂₂ = (1.5, 1.5); Σ = 5: heads 6, 10 → 6; y = 1.5 + 5.4 − 0.2 = 6.7. Terminated: 0.
    # The real reward (100) is not in Eq. 2's target.
    assert y.tolist() == pytest.approx([2.04, 6.7, 0.0])


@pytest.mark.parametrize("algo, expected", [("td3", [1.0 + 0.9 * 1.2, 1.0 + 0.9 * 4.5]), ("ddpg", [1.0 + 0.9 * 1.2, 1.0 + 0.9 * 4.5])])
def test_deterministic_targets_take_the_lower_head_without_an_entropy_term(algo, expected):
    agent = learner(algo, 2, 1, target_noise=0.0) if algo == "td3" else learner(algo, 2, 1)
    agent.rule.actor_target = FixedSampler([[0.3], [0.5]], [0.0, 0.0])
    y = agent.td_target(batch([[0.1, 0.2], [1.0, 2.0]], reward=[1.0, 1.0]))
    assert y.tolist() == pytest.approx(expected)


# ----- the actors' objectives ------------------------------------------------------------------
@pytest.mark.parametrize("algo, ascended", [("sac", [1.2, 4.5]), ("td3", [1.6, 4.5]), ("ddpg", [1.6, 4.5])])
def test_each_actor_ascends_its_own_head(algo, ascended):
    """SAC the min of the twin heads with α·log π; TD3 and DDPG head 1 (Fujimoto et al.), no entropy."""
    agent = learner(algo, 2, 1)
    sampler = FixedSampler([[0.3], [0.5]], [-2.0, 1.0])
    agent.rule.actor = sampler
    obs = torch.tensor([[0.1, 0.2], [1.0, 2.0]])
    loss, log_prob = agent.actor_loss(obs)
    entropy = ALPHA * (-2.0 + 1.0) / 2 if algo == "sac" else 0.0
    assert loss.item() == pytest.approx(entropy - sum(ascended) / 2)
    assert (torch.equal(log_prob, sampler.log_prob) if algo == "sac" else log_prob == 0.0)


class NormalisedCritic(TwinCritic):
    """TwinCritic behind a BatchNorm: the identity in eval mode (fresh running statistics), a
    per-batch normalisation in train mode."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.norm = nn.BatchNorm1d(width)

    def forward(self, x, extra=None):
        return super().forward(self.norm(x), extra)


class NormalisedModel(nn.Module):
    """f_trans(s, a) = BN(s) + a, f_rew = 0: BN(s) = s in eval mode."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.norm = nn.BatchNorm1d(width)

    def step(self, s, a):
        return self.norm(s) + a, torch.zeros(len(s))


def test_the_actor_loss_reads_critic_and_model_in_eval_mode():
    """Each observation's term is its own, whatever the batch: no batch statistics in the critic or
    the model while the actor's loss is built (the numbers of the test above and below hold)."""
    plain = learner("sac", 2, 1)
    plain.critic = NormalisedCritic(2)
    plain.rule.actor = FixedSampler([[0.3], [0.5]], [-2.0, 1.0])
    loss, _ = plain.actor_loss(torch.tensor([[0.1, 0.2], [1.0, 2.0]]))
    assert loss.item() == pytest.approx(ALPHA * (-2.0 + 1.0) / 2 - (1.2 + 4.5) / 2, rel=1e-4)
    assert plain.critic.training  # put back afterwards
    afterstate = learner("as-td3", 2, 2, reward_in_actor=False)
    afterstate.value.model = NormalisedModel(2)
    afterstate.critic = NormalisedCritic(4)
    afterstate.rule.actor = FixedSampler([[0.1, -0.1], [0.5, 0.5]], [0.0, 0.0])
    loss, _ = afterstate.actor_loss(torch.tensor([[0.1, 0.2], [1.0, 1.0]]))
    assert loss.item() == pytest.approx(-GAMMA * (1.6 + 6.0) / 2, rel=1e-4)


@pytest.mark.parametrize("algo", ["as-sac", "as-td3"])
def test_afterstate_actors_ascend_their_head_of_v_through_the_model(algo):
    agent = learner(algo, 2, 2, reward_in_actor=False)
    agent.rule.actor = FixedSampler([[0.1, -0.1], [0.5, 0.5]], [-2.0, 1.0])
    obs = torch.tensor([[0.1, 0.2], [1.0, 1.0]])
    # V(s, x̂₁), x̂₁ = s + a: Σ = 0.3 + 0.3 = 0.6 → heads 1.6, 1.2; Σ = 2 + 3 = 5 → heads 6, 10.
    value = [1.2, 6.0] if algo == "as-sac" else [1.6, 6.0]
    entropy = ALPHA * (-2.0 + 1.0) / 2 if algo == "as-sac" else 0.0
    loss, _ = agent.actor_loss(obs)
    assert loss.item() == pytest.approx(entropy - GAMMA * sum(value) / 2)


class LatentModel(nn.Module):
    """f_trans(s, a) = s + a, f_rew(s, a) = Σs − Σa², and the latent z(s, a) = 2(s + a); no
    `transition`, so imagination without AR goes through step() and multiplies f_rew by 0."""

    def step(self, s, a):
        return s + a, s.sum(-1) - a.pow(2).sum(-1)

    def latent(self, s, a):
        return 2.0 * (s + a)

    def latent_step(self, s, a):
        return s + a, s.sum(-1) - a.pow(2).sum(-1), 2.0 * (s + a)


@pytest.mark.parametrize("critic_input", ["state-latent", "latent"])
def test_latent_critics_read_the_model_latent_in_targets_replayed_inputs_and_the_actor(critic_input):
    config = AlgoConfig(algo="as-ddpg", gamma=GAMMA, hidden_sizes=(8,), critic_input=critic_input, model_latent=2, reward_in_actor=False)
    agent = make_policy_learner(config, 2, 2, task_spec("Pendulum-v1"), model=LatentModel())
    agent.critic, agent.target_critic = TwinCritic(), TwinCritic()
    agent.rule.actor_target = agent.rule.actor = FixedSampler([[0.1, 0.2]], [0.0])
    s, a, s1 = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.5, 0.5]]), torch.tensor([[0.2, 0.1]])
    replayed = Batch(obs=s, action=a, reward=torch.zeros(1), next_obs=s1, terminated=torch.zeros(1))
    # target: z₂ = 2(s₁ + a′) = (0.6, 0.6); f_rew(s₁, a′) = 0.3 − 0.05 = 0.25; V′ (one head: DDPG's min) of
    # [s₁, z₂] (Σ 1.5) or z₂ (Σ 1.2): heads 2.5 and 3 → 2.5, or 2.2 and 2.4 → 2.2.
    value = {"state-latent": 2.5, "latent": 2.2}[critic_input]
    assert agent.td_target(replayed).item() == pytest.approx(0.25 + GAMMA * value)
    # the replayed input: the latent of (s, a) = (3, 1), after s for state-latent
    x, extra = agent.value.real_input(replayed)
    if critic_input == "state-latent":
        assert torch.equal(x, s) and torch.equal(extra, torch.tensor([[3.0, 1.0]]))
    else:
        assert torch.equal(x, torch.tensor([[3.0, 1.0]])) and extra is None
    # the actor: z₁ = 2(s + μ(s)) = (2.2, 0.4); V of [s, z₁] (Σ 3.6: heads 4.6, 7.2) or z₁ (Σ 2.6: 3.6, 5.2), head 1
    loss, _ = agent.actor_loss(s)
    assert loss.item() == pytest.approx(-GAMMA * {"state-latent": 4.6, "latent": 3.6}[critic_input])


def test_an_actor_without_ar_on_a_model_without_transition_gets_no_reward_term():
    agent = learner("as-ddpg", 2, 2, reward_in_actor=False)
    agent.value.model = LatentModel()
    agent.rule.actor = FixedSampler([[0.1, -0.1]], [0.0])
    loss, _ = agent.actor_loss(torch.tensor([[0.1, 0.2]]))
    assert loss.item() == pytest.approx(-GAMMA * 1.6)  # V(s, s + a): Σ 0.6 → head 1 = 1.6, no f_rew


# ----- SAC's temperature ------------------------------------------------------------------------
@pytest.mark.parametrize("log_prob, direction", [(3.0, 1.0), (-3.0, -1.0)])
def test_temperature_rises_when_entropy_is_below_its_target_and_falls_above(log_prob, direction):
    """Target entropy H̄ = −1 (one action dimension): log π = 3 means entropy −3 < H̄, so α must
    grow; log π = −3 means entropy 3 > H̄, so α must shrink. Adam's first step moves log α by its lr."""
    agent = learner("sac", 2, 1, alpha_lr=0.01)
    before = agent.log_alpha.item()
    metrics: dict = {}
    agent.rule.after_actor_step(torch.full((8,), log_prob), metrics)
    assert agent.log_alpha.item() - before == pytest.approx(direction * 0.01, rel=1e-3)
    assert metrics["alpha"].item() == pytest.approx(math.exp(agent.log_alpha.item()))
    assert agent.rule.alpha().item() == pytest.approx(math.exp(agent.log_alpha.item()))
    assert agent.rule.target_entropy == -1.0


def test_temperature_gradient_is_that_of_its_loss():
    log_alpha = torch.tensor(0.3, requires_grad=True)
    log_prob = torch.tensor([0.5, -2.0, 1.5])
    losses.entropy_temperature_loss(log_alpha, log_prob, -1.0).backward()
    # −E[log π + H̄] = −((0.5 − 1) + (−2 − 1) + (1.5 − 1)) / 3 = 1.0
    assert log_alpha.grad.item() == pytest.approx(1.0)
    assert losses.entropy_temperature_grad(log_prob, -1.0).item() == pytest.approx(1.0)
    assert losses.entropy_temperature_loss(torch.tensor(0.3), log_prob, -1.0).item() == pytest.approx(-0.3 * -1.0)


def test_a_given_target_entropy_is_kept():
    assert learner("sac", 2, 3, target_entropy=-0.5).rule.target_entropy == -0.5
    assert learner("sac", 2, 3).rule.target_entropy == -3.0


# ----- TD3: smoothing, delay, Polyak ------------------------------------------------------------
def test_td3_target_noise_is_clipped_and_the_action_kept_in_bounds():
    agent = learner("td3", 2, 1, target_noise=10.0, target_noise_clip=0.5)
    agent.rule.actor_target = FixedSampler([[0.9]] * 4000, [0.0] * 4000)
    torch.manual_seed(0)
    action, log_prob = agent.rule.next_action(torch.zeros(4000, 2))
    assert log_prob == 0.0
    assert action.min().item() == pytest.approx(0.4) and action.max().item() == 1.0  # 0.9 ± 0.5, clamped to [−1, 1]
    assert (action == 1.0).float().mean() > 0.3 and (action.sub(0.4).abs() < 1e-6).float().mean() > 0.3
    agent.rule.actor_target = FixedSampler([[-0.9]] * 4000, [0.0] * 4000)
    low, _ = agent.rule.next_action(torch.zeros(4000, 2))
    assert low.min().item() == -1.0 and low.max().item() == pytest.approx(-0.4)  # −0.9 ± 0.5, clamped below
    ddpg = learner("ddpg", 2, 1)
    ddpg.rule.actor_target = FixedSampler([[0.9]] * 8, [0.0] * 8)
    assert torch.equal(ddpg.rule.next_action(torch.zeros(8, 2))[0], torch.full((8, 1), 0.9))


def real_learner(algo: str, **changes):
    config = AlgoConfig(algo=algo, hidden_sizes=(8,), tau=0.25, **changes)
    return make_policy_learner(config, 3, 1, task_spec("Pendulum-v1"))


def random_batch(n: int = 16) -> Batch:
    g = torch.Generator().manual_seed(0)
    return Batch(obs=torch.randn(n, 3, generator=g), action=torch.rand(n, 1, generator=g) * 2 - 1, reward=torch.randn(n, generator=g),
                 next_obs=torch.randn(n, 3, generator=g), terminated=torch.zeros(n))


def params(module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def test_td3_delays_the_actor_and_the_targets_and_polyak_steps_by_tau():
    agent = real_learner("td3", policy_delay=2)
    actor0, target_actor0, critic0, target_critic0 = (params(m) for m in (agent.actor, agent.rule.actor_target, agent.critic, agent.target_critic))
    metrics = agent.update(random_batch())
    assert agent.updates == 1 and "actor_loss" not in metrics
    assert all(torch.equal(a, b) for a, b in zip(actor0, agent.actor.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(target_critic0, agent.target_critic.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic0, agent.critic.parameters()))
    metrics = agent.update(random_batch())
    assert agent.updates == 2 and "actor_loss" in metrics
    assert not all(torch.equal(a, b) for a, b in zip(actor0, agent.actor.parameters()))
    # θ′ ← (1 − τ)θ′ + τθ, once, after the actor step: τ = 0.25
    for old, new, target in zip(target_actor0, agent.actor.parameters(), agent.rule.actor_target.parameters()):
        assert torch.allclose(target, 0.75 * old + 0.25 * new)
    for old, new, target in zip(target_critic0, agent.critic.parameters(), agent.target_critic.parameters()):
        assert torch.allclose(target, 0.75 * old + 0.25 * new)


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_sac_and_ddpg_step_the_actor_every_update(algo):
    agent = real_learner(algo)
    alpha0 = agent.log_alpha.item()
    for k in (1, 2):
        assert "actor_loss" in agent.update(random_batch()) and agent.updates == k
    assert (agent.log_alpha.item() != alpha0) == (algo == "sac")  # DDPG keeps its (unused) α


# ----- the candidate-set learners' (1 − d) factors ----------------------------------------------
class Sum(nn.Module):
    """A value net V(x) = Σx, (N, 1)."""

    def __init__(self, sign: float = 1.0) -> None:
        super().__init__()
        self.sign = nn.Parameter(torch.tensor(sign))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.sign * x.sum(-1, keepdim=True)


# One user feature, K = 2 candidates of one feature; an (imagined) next user above 1.5 has terminated.
CANDIDATE_TASK = TaskSpec("tiny-candidates", lambda user: user[:, 0] > 1.5, kind="candidates", candidates=(2, 1))
# [u₁, e₁, e₂] per next state; the second transition terminated the episode.
CANDIDATE_BATCH = Batch(obs=torch.zeros(2, 3), action=torch.zeros(2, 1), reward=torch.tensor([1.0, 2.0]),
                        next_obs=torch.tensor([[1.0, 0.5, 2.0], [0.0, 1.0, -1.0]]), terminated=torch.tensor([0.0, 1.0]))


@pytest.mark.parametrize("double_q, expected", [(False, 1.0 + GAMMA * 3.0), (True, 1.0 + GAMMA * 1.5)])
def test_dqn_target_bootstraps_the_greedy_candidate_and_stops_at_termination(double_q, expected):
    config = AlgoConfig(algo="dqn", gamma=GAMMA, hidden_sizes=(4,), double_q=double_q)
    agent = make_policy_learner(config, 3, 1, CANDIDATE_TASK)
    agent.target_net, agent.net = Sum(), Sum(-1.0)  # online −Σ picks the other candidate (Double DQN)
    y, online = agent.td_target(CANDIDATE_BATCH)
    # Q′(u₁, e) = u₁ + e: 1.5 and 3.0; greedy on Q′: 3.0, on the online −Σ: candidate 1, Q′ = 1.5. Terminated: y = r.
    assert y.tolist() == pytest.approx([expected, 2.0])
    assert torch.allclose(online, torch.tensor([[-1.5, -3.0], [-1.0, 1.0]]))


def test_as_dqn_target_masks_imagined_terminal_afterstates_and_real_terminations():
    config = AlgoConfig(algo="as-dqn", gamma=GAMMA, hidden_sizes=(4,), critic_input="afterstate")
    agent = make_policy_learner(config, 3, 1, CANDIDATE_TASK,
                                model=GroundTruthModel(lambda u, e: u + e, lambda u, e: (u * e).sum(-1)))
    agent.target_net = agent.net = agent.scorer.v = Sum()
    y, online = agent.td_target(CANDIDATE_BATCH)
    # u₁ = 1: x̂ = 1.5 (alive, 1.5 is not above 1.5) and 3.0 (terminal); f_rew = 0.5 and 2.0;
    # Q = 0.5 + 0.9·1.5 = 1.85 and 2.0 + 0.9·0·3 = 2.0 → candidate 2: y = 2.0 + 0.9·0 = 2.0.
    # The second transition terminated: y = 0.
    assert y.tolist() == pytest.approx([2.0, 0.0])
    assert online[0].tolist() == pytest.approx([1.85, 2.0])
    scores = agent.scorer.scores(CANDIDATE_BATCH.next_obs)  # acting uses the same Q
    assert torch.allclose(scores, online)
    # u₁ = 0: x̂ = 1 and −1, f_rew = 0: Q = 0.9 and −0.9, so the greedy choices are candidates 2 and 1.
    assert np.array_equal(agent.policy.act_deterministic(CANDIDATE_BATCH.next_obs.numpy()), [1, 0])


def test_q_std_is_the_spread_of_the_online_values_over_the_next_candidates():
    config = AlgoConfig(algo="dqn", gamma=GAMMA, hidden_sizes=(4,))
    agent = make_policy_learner(config, 3, 1, CANDIDATE_TASK)
    agent.target_net = Sum()
    agent.net = agent.scorer.q = Sum(-1.0)
    # online values at s₁: (−1.5, −3.0) and (−1.0, 1.0); sample stds 0.75·√2 and √2
    assert float(agent.update(CANDIDATE_BATCH)["q_std"]) == pytest.approx((0.75 * math.sqrt(2) + math.sqrt(2)) / 2)


# ----- what each algorithm builds and keeps -----------------------------------------------------
@pytest.mark.parametrize("algo, heads, extra", [("sac", 2, {"alpha_opt"}), ("td3", 2, {"actor_target", "alpha_opt"} - {"alpha_opt"}),
                                                ("ddpg", 1, {"actor_target"})])
def test_each_rule_builds_its_heads_and_checkpoints_its_own_parts(algo, heads, extra):
    """Twin critics for SAC and TD3, one for DDPG; the state layout is the checkpoint format (old
    run folders load by these names)."""
    agent = real_learner(algo)
    assert agent.critic(torch.zeros(5, 3), torch.zeros(5, 1)).shape == (heads, 5)
    assert set(agent.state_dict()) == {"actor", "critic", "critic_target", "actor_opt", "critic_opt", "log_alpha", "counters", *extra}


@pytest.mark.parametrize("critic_input", ["state-afterstate", "afterstate", "state-latent", "latent"])
def test_every_critic_input_builds_a_critic_of_the_right_width_and_updates(critic_input):
    from afterstate_rl.learners import build

    config = AlgoConfig(algo="as-sac", hidden_sizes=(8,), model_hidden=8, model_latent=4, critic_input=critic_input)
    agent = build(config, 3, 1, task_spec("Pendulum-v1"))
    metrics = agent.update(random_batch())
    assert all(math.isfinite(float(v)) for v in metrics.values())
