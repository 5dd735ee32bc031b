"""The update path's speed helpers compute exactly what the plain torch forms compute."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from afterstate_rl.envs import task_spec
from afterstate_rl.learners import AlgoConfig, Batch, build, losses
from afterstate_rl.learners.config import cpu_has_bf16
from afterstate_rl.learners.networks import EnsembleCritic
from afterstate_rl.learners.optim import FusedAdam, fp32_precision, polyak


def _steps(net: nn.Module, opt: torch.optim.Optimizer, seed: int, steps: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        x = torch.randn(32, 5, generator=gen)
        net(x, None).pow(2).mean().backward()
        opt.step()


def test_fused_adam_is_bit_identical_to_torch_adam_and_its_state_interchangeable():
    torch.manual_seed(0)
    ours = EnsembleCritic(2, 5, (16, 16))
    theirs = copy.deepcopy(ours)
    opt_ours = FusedAdam(ours.parameters(), lr=1e-2)
    opt_theirs = torch.optim.Adam(theirs.parameters(), lr=1e-2, fused=True)
    _steps(ours, opt_ours, seed=1, steps=6)
    _steps(theirs, opt_theirs, seed=1, steps=6)
    for a, b in zip(ours.parameters(), theirs.parameters()):
        assert torch.equal(a, b)
    assert opt_ours.state_dict()["state"][0]["step"] == 6

    # A learning-rate change reaches the direct path, and torch's state loads into ours.
    resumed = copy.deepcopy(theirs)
    opt_resumed = FusedAdam(resumed.parameters(), lr=1e-2)
    opt_resumed.load_state_dict(copy.deepcopy(opt_theirs.state_dict()))  # as a checkpoint would: torch shares tensors otherwise
    for opt in (opt_resumed, opt_theirs):
        opt.param_groups[0]["lr"] = 3e-3
    _steps(resumed, opt_resumed, seed=2, steps=3)
    _steps(theirs, opt_theirs, seed=2, steps=3)
    for a, b in zip(resumed.parameters(), theirs.parameters()):
        assert torch.equal(a, b)


def test_fused_adam_skips_a_parameter_without_gradient_as_torch_does():
    torch.manual_seed(0)
    used, unused = nn.Parameter(torch.randn(4)), nn.Parameter(torch.randn(4))
    opt = FusedAdam([used, unused], lr=0.1)
    for _ in range(3):  # the direct path is taken from the second step on
        opt.zero_grad()
        used.pow(2).sum().backward()
        opt.step()
    before = unused.detach().clone()
    opt.zero_grad()
    (used.sum() * 0 + used.pow(2).sum()).backward()
    opt.step()
    assert torch.equal(unused, before) and unused not in opt.state
    unused.grad = torch.ones(4)
    opt.step()
    assert not torch.equal(unused, before)  # now stepped, with its own fresh state
    assert int(opt.state[unused]["step"]) == 1


def test_temperature_gradient_is_the_loss_gradient():
    log_alpha = torch.tensor(-0.7, requires_grad=True)
    log_prob = torch.randn(64)
    losses.entropy_temperature_loss(log_alpha, log_prob, target_entropy=-6.0).backward()
    torch.testing.assert_close(losses.entropy_temperature_grad(log_prob, -6.0), log_alpha.grad)


def test_polyak_follows_the_source_it_is_given():
    torch.manual_seed(0)
    target, first, second = (nn.BatchNorm1d(3) for _ in range(3))
    for m in (first, second):
        nn.init.normal_(m.weight)
        m.running_mean.normal_()
        m.num_batches_tracked.fill_(7)
    polyak(target, first, 1.0)
    assert torch.equal(target.weight, first.weight) and torch.equal(target.running_mean, first.running_mean)
    assert int(target.num_batches_tracked) == 7
    polyak(target, second, 0.5)  # a new source is not served from the first one's cached lists
    torch.testing.assert_close(target.weight, (first.weight + second.weight) / 2)
    torch.testing.assert_close(target.running_mean, (first.running_mean + second.running_mean) / 2)


@pytest.mark.skipif(not cpu_has_bf16(), reason="this CPU has no bfloat16 matrix instructions")
def test_bf16_precision_rounds_matmul_inputs_inside_only_and_the_learners_use_it():
    a, b = torch.randn(64, 256, dtype=torch.float64), torch.randn(256, 64, dtype=torch.float64)
    exact = a @ b
    a32, b32 = a.float(), b.float()
    with fp32_precision("bf16"):
        reduced = a32 @ b32
    ieee = a32 @ b32
    assert (ieee.double() - exact).abs().max() < 1e-3  # float32 again after the block
    error = (reduced.double() - exact).abs().max()
    assert 1e-3 < error < 0.5  # bf16's 8-bit mantissa, float32 accumulation

    def updated_critic(precision: str) -> torch.Tensor:
        torch.manual_seed(0)
        agent = build(AlgoConfig(algo="as-sac", hidden_sizes=(32,), model_hidden=32, fp32_precision=precision), 3, 1,
                      task_spec("Pendulum-v1"))
        gen = torch.Generator().manual_seed(1)
        batch = Batch(obs=torch.randn(64, 3, generator=gen), action=torch.rand(64, 1, generator=gen) * 2 - 1,
                      reward=torch.randn(64, generator=gen), next_obs=torch.randn(64, 3, generator=gen), terminated=torch.zeros(64))
        agent.update(batch)
        return torch.cat([p.detach().flatten() for p in [*agent.policy_learner.critic.parameters(), *agent.model_learner.model.parameters()]])

    ieee_params, bf16_params = updated_critic("ieee"), updated_critic("bf16")
    assert not torch.equal(ieee_params, bf16_params)
    torch.testing.assert_close(bf16_params, ieee_params, atol=5e-3, rtol=0)  # one Adam step of lr 1e-3 apart at most
    assert torch.backends.mkldnn.matmul.fp32_precision != "bf16"


@pytest.mark.skipif(not cpu_has_bf16(), reason="this CPU has no bfloat16 matrix instructions")
def test_autocast_bf16_computes_convolutions_in_bfloat16_and_keeps_paint_canvases_rewards_and_weights_float32():
    from afterstate_rl.run import RunConfig
    from afterstate_rl.envs import task_kind

    a = torch.randn(8, 16)
    with fp32_precision("autocast-bf16"):
        assert (a @ a.T).dtype == torch.bfloat16
    assert (a @ a.T).dtype == torch.float32  # and not after the block

    def updated(precision: str):
        config = RunConfig.from_flat({"env": "afterstate_rl/PaintGym-v0", "algo": "as-ddpg", "canvas_size": 16, "num_envs": 2,
                                      "max_episode_steps": 4, "batch_size": 8, "hidden_sizes": [16], "fp32_precision": precision})
        kind = task_kind(config.task)
        torch.manual_seed(0)
        agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
        gen = torch.Generator().manual_seed(1)
        obs = torch.rand(8, *kind.obs_shape, generator=gen)
        next_obs = obs.clone()
        next_obs[:, :3] = torch.rand(8, 3, 16, 16, generator=gen)
        batch = Batch(obs=obs, action=torch.rand(8, kind.act_dim, generator=gen) * 2 - 1, reward=torch.randn(8, generator=gen),
                      next_obs=next_obs, terminated=torch.zeros(8))
        with fp32_precision(precision):
            imagined, reward = agent.policy_learner.model.step(batch.obs, batch.action)
        assert imagined.dtype == reward.dtype == torch.float32  # the canvas is composited, and its L2 reward taken, in float32
        agent.update(batch)
        agent.update(batch)
        params = [*agent.policy_learner.critic.parameters(), *agent.policy_learner.actor.parameters(), *agent.model_learner.model.parameters()]
        assert all(p.dtype == torch.float32 for p in params)
        return torch.cat([p.detach().flatten() for p in params])

    ieee, autocast = updated("ieee"), updated("autocast-bf16")
    assert not torch.equal(ieee, autocast)
    torch.testing.assert_close(autocast, ieee, atol=5e-3, rtol=0)  # two Adam steps of lr ≤ 1e-3 apart at most
