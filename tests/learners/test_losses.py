"""The afterstate maths on tiny tensors, checked against numbers worked out by hand."""

import dataclasses
import math

import pytest
import torch
from torch import nn

from afterstate_rl.envs import task_spec
from afterstate_rl.learners import AlgoConfig, Batch, build, losses, make_policy_learner
from afterstate_rl.learners.world_model import GroundTruthModel

GAMMA = 0.9


def test_afterstate_target_by_hand():
    # y = (1 − d₁)[f_rew(s₁, a′) + γ(1 − d̂₂) V′ − α log π]
    y = losses.afterstate_target(
        terminated=torch.tensor([0.0, 1.0, 0.0]),
        next_reward=torch.tensor([1.0, 5.0, -2.0]),
        next_value=torch.tensor([10.0, 10.0, 4.0]),
        imagined_terminated=torch.tensor([0.0, 0.0, 1.0]),
        next_log_prob=torch.tensor([-1.0, 0.0, 0.5]),
        gamma=GAMMA,
        alpha=0.2,
    )
    assert torch.allclose(y, torch.tensor([1.0 + 9.0 + 0.2, 0.0, -2.0 - 0.1]))


def test_q_target_bootstraps_through_truncation_not_termination():
    y = losses.q_target(torch.tensor([1.0, 1.0]), torch.tensor([0.0, 1.0]), torch.tensor([3.0, 3.0]), 0.0, GAMMA, 0.0)
    assert torch.allclose(y, torch.tensor([1.0 + 2.7, 1.0]))


def test_afterstate_actor_loss_by_hand():
    value, reward = torch.tensor([2.0, 4.0]), torch.tensor([1.0, -1.0])
    with_reward = losses.afterstate_actor_loss(value, reward, 0.0, torch.tensor([0.5, 0.5]), GAMMA, 0.1)
    assert with_reward.item() == pytest.approx(-((1.0 + 1.8 - 0.05) + (-1.0 + 3.6 - 0.05)) / 2)
    terminal = losses.afterstate_actor_loss(value, 0.0, torch.tensor([1.0, 0.0]), 0.0, GAMMA, 0.0)
    assert terminal.item() == pytest.approx(-(0.0 + 3.6) / 2)


def test_critic_loss_sums_heads():
    pred = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    assert losses.critic_loss(pred, torch.tensor([1.0, 1.0])).item() == pytest.approx(0.5 + 6.5)


class ConstantCritic(nn.Module):
    """V_i(x) = w_i · Σx: head 0 weight 1, head 1 weight 2 (so min picks head 0 for Σx > 0)."""

    def __init__(self):
        super().__init__()
        self.w = nn.Parameter(torch.tensor([1.0, 2.0]))

    def forward(self, x, extra=None):
        assert extra is None  # afterstate critics take the stacked states only
        return self.w[:, None] * x.sum(-1)[None]


def known_agent(algo: str, critic_input: str = "state-afterstate", reward_in_actor: bool = True) -> object:
    """An agent whose models are f_trans(s, a) = s + a, f_rew(s, a) = Σs − a², both exact."""
    config = AlgoConfig(algo=algo, gamma=GAMMA, critic_input=critic_input, reward_in_actor=reward_in_actor,
                        models="ground-truth", hidden_sizes=(4,), target_noise=0.0)
    model = GroundTruthModel(lambda s, a: s + a, lambda s, a: s.sum(-1) - a.pow(2).sum(-1))
    learner = make_policy_learner(config, 2, 2, task_spec("Pendulum-v1"), model=model)
    learner.critic, learner.target_critic = ConstantCritic(), ConstantCritic()
    learner.rule.actor_target = learner.rule.actor = lambda s: torch.full_like(s, 0.5)  # a′ = μ′(s₁) = μ(s) = 0.5 everywhere
    return learner


@pytest.mark.parametrize("terminated", [0.0, 1.0])
def test_agent_afterstate_target_with_known_models(terminated):
    agent = known_agent("as-ddpg")
    s1 = torch.tensor([[1.0, 2.0]])
    batch = Batch(obs=torch.zeros(1, 2), action=torch.zeros(1, 2), reward=torch.tensor([100.0]),
             next_obs=s1, terminated=torch.tensor([terminated]))
    # a′ = (0.5, 0.5); f_rew(s₁, a′) = 3 − 0.5 = 2.5; x̂₂ = (1.5, 2.5); V′(s₁, x̂₂) = Σ(1, 2, 1.5, 2.5) = 7 (DDPG: one head
    # is the min of the ConstantCritic's two heads). The real reward 100 must not appear.
    expected = (1.0 - terminated) * (2.5 + GAMMA * 7.0)
    assert agent.td_target(batch).item() == pytest.approx(expected)


def test_agent_single_input_target_drops_state():
    agent = known_agent("as-ddpg", critic_input="afterstate")
    batch = Batch(obs=torch.zeros(1, 2), action=torch.zeros(1, 2), reward=torch.zeros(1),
             next_obs=torch.tensor([[1.0, 2.0]]), terminated=torch.zeros(1))
    assert agent.td_target(batch).item() == pytest.approx(2.5 + GAMMA * (1.5 + 2.5))


@pytest.mark.parametrize("reward_in_actor", [True, False])
def test_agent_actor_objective_with_known_models(reward_in_actor):
    agent = known_agent("as-ddpg", reward_in_actor=reward_in_actor)
    obs = torch.tensor([[1.0, 2.0]])
    # μ(s) = (0.5, 0.5): x̂₁ = (1.5, 2.5), V(s, x̂₁) = 3 + 4 = 7; f_rew(s, μ(s)) = 3 − 0.5 = 2.5.
    loss, _ = agent.actor_loss(obs)
    assert loss.item() == pytest.approx(-((2.5 if reward_in_actor else 0.0) + GAMMA * 7.0))


def test_actor_without_ar_never_runs_the_reward_model_and_gets_the_same_gradient():
    """reward_in_actor=False multiplies f_rew by 0 in Eq. 3; the learned model then skips f_rew
    (WorldModel.transition), which must change neither the loss nor the actor's gradient."""
    torch.manual_seed(0)
    agent = build(AlgoConfig(algo="as-sac", reward_in_actor=False, hidden_sizes=(16,), model_hidden=16), 3, 1,
                  task_spec("Pendulum-v1")).policy_learner
    calls = []
    agent.model.reward_model.register_forward_hook(lambda *args: calls.append(1))
    obs = torch.randn(8, 3)
    torch.manual_seed(1)
    loss, _ = agent.actor_loss(obs)
    grads = torch.autograd.grad(loss, list(agent.actor.parameters()))
    assert calls == []
    transition = agent.model.transition
    agent.model.transition = None  # the fallback: step(), f_rew computed then multiplied by 0
    torch.manual_seed(1)
    loss_via_step, _ = agent.actor_loss(obs)
    agent.model.transition = transition
    assert calls == [1]
    assert torch.equal(loss, loss_via_step)
    for g, g_step in zip(grads, torch.autograd.grad(loss_via_step, list(agent.actor.parameters()))):
        assert torch.equal(g, g_step)


def test_imagined_termination_known_vs_value():
    """Hopper's termination fn marks an imagined fall; 'known' masks V′ there, 'value' does not."""
    for mode, expected in (("known", 0.0), ("value", None)):
        config = AlgoConfig(algo="as-ddpg", gamma=GAMMA, imagined_termination=mode, hidden_sizes=(4,))
        agent = make_policy_learner(config, 11, 3, task_spec("Hopper-v5"),
                                    model=GroundTruthModel(lambda s, a: s, lambda s, a: torch.zeros(s.shape[0])))
        agent.target_critic = ConstantCritic()
        fallen = torch.zeros(1, 11)  # z = 0 < 0.7: unhealthy, so the imagined next state is terminal
        batch = Batch(obs=fallen, action=torch.zeros(1, 3), reward=torch.zeros(1),
                 next_obs=fallen + torch.tensor([[0.0, 0.1] + [0.0] * 9]), terminated=torch.zeros(1))
        y = agent.td_target(batch).item()
        if expected is None:
            assert y == pytest.approx(GAMMA * 0.2)  # V′(s₁, x̂₂) = Σ(s₁) + Σ(x̂₂) = 0.1 + 0.1
        else:
            assert y == expected


def test_actor_step_leaves_critic_and_model_untouched():
    agent = build(AlgoConfig(algo="as-sac", hidden_sizes=(16,), model_hidden=16), 3, 1, task_spec("Pendulum-v1")).policy_learner
    assert agent.model is not None
    critic_before = [p.detach().clone() for p in agent.critic.parameters()]
    model_before = [p.detach().clone() for p in agent.model.parameters()]
    loss, _ = agent.actor_loss(torch.randn(8, 3))
    loss.backward()
    assert all(p.grad is None for p in agent.critic.parameters())
    assert all(p.grad is None for p in agent.model.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.actor.parameters())
    assert all(torch.equal(a, b) for a, b in zip(critic_before, agent.critic.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(model_before, agent.model.parameters()))
    assert all(p.requires_grad for p in agent.critic.parameters())  # unfrozen afterwards


def test_sac_log_prob_matches_change_of_variables():
    from afterstate_rl.learners.networks import GaussianActor

    torch.manual_seed(0)
    actor = GaussianActor(3, 2, (8,))
    obs = torch.randn(5, 3)
    torch.manual_seed(1)
    action, log_prob = actor.sample(obs)
    mean, log_std = actor._mean_log_std(obs)
    normal = torch.distributions.Normal(mean, log_std.exp())
    pre = torch.atanh(action.clamp(-1 + 1e-6, 1 - 1e-6))
    expected = (normal.log_prob(pre) - torch.log(1 - action.pow(2) + 1e-12)).sum(-1)
    assert torch.allclose(log_prob, expected, atol=1e-3)
    assert math.isfinite(log_prob.sum().item())
    torch.manual_seed(1)  # acting draws the same action from the same noise, without log π
    assert torch.equal(actor.sample_action(obs), action)


def test_action_penalty_adds_pre_tanh_l2_and_pulls_a_saturated_actor_back():
    import dataclasses

    config = AlgoConfig(algo="ddpg", hidden_sizes=(16,), actor_lr=1e-2)
    plain_learner = make_policy_learner(config, 3, 1, task_spec("Pendulum-v1"))
    agent = make_policy_learner(dataclasses.replace(config, action_penalty=0.5), 3, 1, task_spec("Pendulum-v1"))
    agent.actor.load_state_dict(plain_learner.actor.state_dict())
    agent.critic.load_state_dict(plain_learner.critic.state_dict())
    obs = torch.randn(32, 3)
    plain, _ = plain_learner.actor_loss(obs)
    penalised, _ = agent.actor_loss(obs)
    with torch.no_grad():
        expected = 0.5 * agent.actor.pre_tanh(obs).pow(2).mean()
    assert (penalised - plain).item() == pytest.approx(expected.item(), rel=1e-5)

    with torch.no_grad():  # saturate: μ(s) = tanh(u) with u ≈ 8 for every s, where tanh' ≈ 5e-7
        agent.actor.net[-1].bias.fill_(8.0)
    for _ in range(300):
        loss, _ = agent.actor_loss(obs)
        agent.actor_opt.zero_grad()
        loss.backward()
        agent.actor_opt.step()
    assert agent.actor.pre_tanh(obs).abs().mean().item() < 1.0  # without the penalty it stays at 5-16


def test_action_penalty_is_refused_for_sac_and_negative():
    with pytest.raises(ValueError, match="action_penalty"):
        AlgoConfig(algo="as-sac", action_penalty=0.1)
    with pytest.raises(ValueError, match="action_penalty=-1"):
        AlgoConfig(algo="ddpg", action_penalty=-1.0)


def test_mbpo_ensemble_losses_by_hand():
    # Two members, one row, one target dimension. Member 0: μ 1, y 0, log σ² 0 → 1·e⁰ + 0 = 1;
    # member 1: μ 3, y 1, log σ² log 2 → 4/2 + log 2. Summed over members.
    mean = torch.tensor([[[1.0]], [[3.0]]])
    log_var = torch.tensor([[[0.0]], [[math.log(2.0)]]])
    target = torch.tensor([[[0.0]], [[1.0]]])
    assert losses.gaussian_ensemble_nll(mean, log_var, target).item() == pytest.approx(1.0 + 2.0 + math.log(2.0))
    # means over rows and dimensions, not sums: two identical rows give the same loss
    two = losses.gaussian_ensemble_nll(mean.repeat(1, 2, 3), log_var.repeat(1, 2, 3), target.repeat(1, 2, 3))
    assert two.item() == pytest.approx(1.0 + 2.0 + math.log(2.0))
    assert losses.log_var_bound_penalty(torch.tensor([1.0, 2.0]), torch.tensor([-3.0, -1.0])).item() == pytest.approx(0.01 * 7.0)
    assert losses.log_var_bound_penalty(torch.tensor([1.0]), torch.tensor([-1.0]), weight=0.5).item() == pytest.approx(1.0)


def test_soft_bounds_pass_values_inside_and_squash_values_outside():
    high, low = torch.tensor([0.5]), torch.tensor([-10.0])
    inside = losses.soft_bound_log_var(torch.tensor([-2.0]), high, low)
    # l ← 0.5 − softplus(0.5 − (−2)) = 0.5 − softplus(2.5); then −10 + softplus(l + 10)
    first = 0.5 - math.log1p(math.exp(2.5))
    assert inside.item() == pytest.approx(-10.0 + math.log1p(math.exp(first + 10.0)), rel=1e-5)
    assert losses.soft_bound_log_var(torch.tensor([50.0]), high, low).item() == pytest.approx(0.5, abs=1e-4)
    assert losses.soft_bound_log_var(torch.tensor([-50.0]), high, low).item() == pytest.approx(-10.0, abs=1e-4)


def test_imagined_termination_learned_masks_where_the_world_models_classifier_says_terminal():
    """'learned' masks V′ where the world model's classifier calls the imagined s₁ terminal,
    and bootstraps where it does not, as 'known' does with the task's function."""
    from afterstate_rl.learners.world_model import WorldModel

    config = AlgoConfig(algo="as-ddpg", gamma=GAMMA, imagined_termination="learned", hidden_sizes=(4,), model_hidden=8)
    model = WorldModel(11, 3, 8, 4, termination=True)
    agent = make_policy_learner(config, 11, 3, task_spec("Hopper-v5"), model=model)
    agent.target_critic = ConstantCritic()
    batch = Batch(obs=torch.zeros(1, 11), action=torch.zeros(1, 3), reward=torch.zeros(1),
                  next_obs=torch.tensor([[0.0, 0.1] + [0.0] * 9]), terminated=torch.zeros(1))
    head, y = model.termination[-1], {}
    for bias in (10.0, -10.0):  # the classifier says terminal everywhere, then nowhere
        with torch.no_grad():
            head.weight.zero_()
            head.bias.fill_(bias)
        y[bias] = agent.td_target(batch).item()
    with torch.no_grad():
        model.eval()
        next_action = agent.rule.actor_target(batch.next_obs)  # DDPG's a′: the target actor, no noise
        imagined = model.transition(batch.next_obs, next_action)
    # y = f_rew(s₁, a′) + γ(1 − d̂)·min_i V′_i(s₁, x̂₂), V′_i = w_i·Σ of its inputs: masked, the γV′ term is gone
    total = float(batch.next_obs.sum() + imagined.sum())
    assert y[-10.0] - y[10.0] == pytest.approx(GAMMA * min(total, 2 * total), abs=1e-5)
    value = make_policy_learner(dataclasses.replace(config, imagined_termination="value"), 11, 3, task_spec("Hopper-v5"), model=model)
    value.actor.load_state_dict(agent.actor.state_dict())
    value.rule.actor_target.load_state_dict(agent.rule.actor_target.state_dict())
    value.target_critic = ConstantCritic()
    assert value.td_target(batch).item() == pytest.approx(y[-10.0], abs=1e-6)  # never terminal: as trusting V


def test_the_termination_classifier_learns_the_replayed_flags_and_counts_its_errors():
    from afterstate_rl.learners.model_learner import ModelLearner
    from afterstate_rl.learners.world_model import WorldModel

    torch.manual_seed(0)
    model = WorldModel(4, 1, 32, 8, termination=True)
    learner = ModelLearner(model, 3e-3)

    def batch(n: int = 256) -> Batch:
        obs, next_obs = torch.randn(n, 4), torch.randn(n, 4)
        return Batch(obs=obs, action=torch.rand(n, 1) * 2 - 1, reward=torch.zeros(n), next_obs=next_obs,
                     terminated=(next_obs[:, 0] > 1.5).float())  # rare (about 7%), a function of s₁ as Hopper's health check

    first = learner.update(batch())
    for _ in range(1000):
        metrics = learner.update(batch())
    assert metrics["termination_loss"] < 0.5 * first["termination_loss"]
    held = batch(4000)
    predicted = model.terminal(held.next_obs)
    tp = float((predicted * held.terminated).sum())
    assert tp / float(predicted.sum()) > 0.85 and tp / float(held.terminated.sum()) > 0.95  # precision, recall
    counted = learner.update(held)  # the counts are of the batch, predicted before its step
    assert float(counted["termination_tp"] + counted["termination_fn"]) == float(held.terminated.sum())
    assert float(counted["termination_tp"] + counted["termination_fp"]) == float(predicted.sum())


def test_learned_termination_needs_a_learned_world_model():
    with pytest.raises(ValueError, match="imagined_termination='learned' is a classifier the learned world model trains"):
        AlgoConfig(algo="as-sac", models="ground-truth", imagined_termination="learned")
    with pytest.raises(ValueError, match="imagined_termination='learned'"):
        AlgoConfig(algo="mbpo-as", imagined_termination="learned")


def test_the_next_state_world_model_predicts_s1_itself_as_the_papers_autoencoder():
    """dynamics_target=next_state (D.2): the decoder's output is the normalised s₁, with no
    skip from s; delta (the default): s + the denormalised Δs."""
    from afterstate_rl.learners.world_model import WorldModel

    obs, action = torch.tensor([[3.0, -1.0]]), torch.zeros(1, 1)
    for target, expected in (("next_state", torch.zeros(1, 2)), ("delta", obs)):
        model = WorldModel(2, 1, 8, 4, target=target)
        decoder = model.dynamics.decoder[-1]
        with torch.no_grad():
            decoder.weight.zero_()
            decoder.bias.zero_()  # decodes 0: the normalised mean of its target (running stats at their start: mean 0, var 1)
        assert torch.allclose(model.transition(obs, action), expected, atol=1e-5), target
        _, metrics = model.loss(obs, action, torch.zeros(1), obs + 1.0)
        assert torch.isfinite(metrics["dynamics_loss"])
    assert AlgoConfig(algo="as-sac", dynamics_target="next_state").dynamics_target == "next_state"
    with pytest.raises(ValueError, match="dynamics_target='s1' is not one of delta, next_state"):
        AlgoConfig(algo="as-sac", dynamics_target="s1")
