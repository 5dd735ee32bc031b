"""PaintGym end to end: AS-DDPG (learned cVAE and GT renderer) and DDPG train at 32×32 through
the local runtime, evaluation writes the Fig. 3 grid, runs resume, bad data paths fail early."""

import json

import cv2
import numpy as np
import pytest
import torch
from afterstate_rl.run import LocalRuntime, RunConfig
from afterstate_rl.envs.paint.env import GRID_LABEL_WIDTH

from afterstate_rl.cli import main

PAINT = dict(env="afterstate_rl/PaintGym-v0", canvas_size=32, dataset_limit=48, num_envs=4, max_episode_steps=10,
             batch_size=16, hidden_sizes=[32], buffer_size=2_000, warmup_steps=40, updates_per_step=0.25,
             eval_episodes=4, progress=False)


def _config(**overrides):
    return RunConfig.from_flat({**PAINT, **overrides})


@pytest.mark.parametrize("algo,models", [("as-ddpg", "learned"), ("ddpg", "learned"), ("as-ddpg", "ground-truth")])
def test_paint_trains_end_to_end_and_writes_the_grid(tmp_path, algo, models):
    steps = 120 if models == "ground-truth" else 240
    runtime = LocalRuntime(_config(algo=algo, models=models, total_steps=steps, eval_interval=steps, checkpoint_interval=steps), tmp_path)
    row = runtime.run()
    assert runtime.env_step == steps and runtime.updates == int(0.25 * (steps - 40))
    assert len(runtime.replay) == steps
    assert np.isfinite(row["critic_loss"]) and np.isfinite(row["actor_loss"])
    if algo == "as-ddpg" and models == "learned":
        assert np.isfinite(row["dynamics_loss"]) and row["canvas_mse"] < 0.5
    record = json.loads((tmp_path / "eval" / f"step_{steps:012d}.json").read_text())
    assert 0.0 <= record["relative_l2"] < 10 and len(record["returns"]) == 4
    assert record["relative_l2"] == pytest.approx(1 - record["mean"])
    grid = cv2.imread(str(tmp_path / "eval" / f"step_{steps:012d}.png"))
    assert grid.shape == (64, GRID_LABEL_WIDTH + 32 * 10, 3)  # a row of targets over a row of canvases, 10 columns, named
    assert grid[:32, GRID_LABEL_WIDTH : GRID_LABEL_WIDTH + 4 * 32].max() > 0  # the targets are there


def test_paint_run_resumes_with_its_canvas_replay(tmp_path, capsys):
    first = LocalRuntime(_config(algo="as-ddpg", total_steps=80, eval_interval=80, checkpoint_interval=80), tmp_path)
    first.run()
    resumed = LocalRuntime(_config(algo="as-ddpg", total_steps=120, eval_interval=80, checkpoint_interval=80), tmp_path, resume=True)
    assert resumed.env_step == 80 and resumed.replay.same_contents(first.replay)
    resumed.run()
    assert resumed.env_step == 120 and len(resumed.replay) == 120

    # `afterstate eval` paints held-out targets with the latest checkpoint, writes the grid and a video.
    video = tmp_path / "episode.mp4"
    assert main(["eval", str(tmp_path), "--episodes", "3", "--video", str(video)]) == 0
    record = json.loads((tmp_path / "eval" / "checkpoint_step_000000000120.json").read_text())
    assert record["episodes"] == 3 and record["relative_l2"] == pytest.approx(1 - record["mean"])
    assert cv2.imread(str(tmp_path / "eval" / "checkpoint_step_000000000120.png")).shape == (64, GRID_LABEL_WIDTH + 320, 3)
    frames = cv2.VideoCapture(str(video))
    assert int(frames.get(cv2.CAP_PROP_FRAME_COUNT)) == 10  # one frame per step of the 10-step episode
    # --video without a path writes beside the evaluation's JSON, and every file written is named.
    capsys.readouterr()
    assert main(["eval", str(tmp_path), "--episodes", "1", "--video"]) == 0
    beside = tmp_path / "eval" / "checkpoint_step_000000000120.mp4"
    assert beside.is_file() and str(beside) in capsys.readouterr().out


def test_bad_paint_configs_fail_before_any_work(tmp_path, capsys):
    base = ["train", "--env", "afterstate_rl/PaintGym-v0", "--no-progress"]
    missing = tmp_path / "nowhere"
    assert main([*base, "--run-dir", str(tmp_path / "a"), "--set", "dataset=folder", "--set", f"data_path={missing}"]) == 2
    assert str(missing) in capsys.readouterr().err
    assert main([*base, "--run-dir", str(tmp_path / "b"), "--set", "dataset=folder"]) == 2
    assert "needs data_path" in capsys.readouterr().err
    assert main([*base, "--run-dir", str(tmp_path / "c"), "--set", "critic_input=state-latent"]) == 2
    assert "not available on PaintGym" in capsys.readouterr().err
    assert main([*base, "--run-dir", str(tmp_path / "d"), "--set", "canvas_size=40"]) == 2
    assert "multiple of 16" in capsys.readouterr().err
    assert not any((tmp_path / name).exists() for name in "abcd")


@pytest.mark.parametrize("algo,encoder", [("sac", "small"), ("td3", "small"), ("as-sac", "small"), ("as-td3", "small"),
                                          ("as-ddpg", "resnet18")])
def test_every_algorithm_updates_on_paint_planes(algo, encoder):
    """One model and one policy update of each agent on a batch of 32×32 PaintGym planes; the
    actor's weights move and every loss is finite (SAC/TD3 and ResNet-18 are not in the runs above)."""
    import torch
    from afterstate_rl.envs import PaintConfig, TaskConfig
    from afterstate_rl.learners import AlgoConfig, Batch, build

    torch.manual_seed(0)
    task = TaskConfig(env="afterstate_rl/PaintGym-v0", paint=PaintConfig(canvas_size=32), max_episode_steps=10)
    agent = build(AlgoConfig(algo=algo, encoder=encoder, hidden_sizes=(32,), batch_size=4, policy_delay=1), (7, 32, 32), 13, task.spec())
    planes = torch.rand(4, 7, 32, 32)
    batch = Batch(obs=planes, next_obs=torch.cat([torch.rand(4, 3, 32, 32), planes[:, 3:6], planes[:, 6:7] + 0.1], 1),
                  action=torch.rand(4, 13) * 2 - 1, reward=torch.randn(4), terminated=torch.zeros(4))
    before = [p.detach().clone() for p in agent.policy.actor.parameters()]
    metrics = agent.update(batch)
    assert all(torch.isfinite(v).all() for v in metrics.values()) and "actor_loss" in metrics
    assert ("dynamics_loss" in metrics) == algo.startswith("as-")
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.policy.actor.parameters()))
    assert agent.policy.act(planes.numpy()).shape == (4, 13)


def test_wgan_discriminator_learns_to_tell_targets_from_canvases_and_rewards_through_it():
    import torch
    from afterstate_rl.envs.paint import PaintVectorEnv, WGANReward

    torch.manual_seed(0)
    wgan = WGANReward()
    target, fake = torch.rand(16, 3, 32, 32), torch.rand(16, 3, 32, 32) * 0.2
    first = wgan.update(fake, target)["wgan_distance"]
    for _ in range(30):
        last = wgan.update(fake, target)["wgan_distance"]
    assert last > first + 0.1  # D(real) − D(fake) grows as D learns
    # The reward is D(C₁, I) − D(C, I), differentiable in the canvas, with D's weights left alone.
    canvas = fake.clone().requires_grad_(True)
    wgan.optimizer.zero_grad(set_to_none=True)
    reward = wgan.reward(canvas, target, target)
    reward.sum().backward()
    assert reward.mean() > 0 and canvas.grad.abs().sum() > 0
    assert all(p.grad is None for p in wgan.discriminator.parameters())
    # The env with reward="wgan" pays exactly that difference.
    env = PaintVectorEnv(2, canvas_size=32, dataset_limit=8, episode_steps=4, reward="wgan", wgan=wgan)
    obs, _ = env.reset(seed=0)
    before = env.canvas.clone()
    _, paid, *_ = env.step(np.random.default_rng(0).uniform(0, 1, (2, 13)).astype(np.float32))
    targets = torch.from_numpy(obs["target"]).permute(0, 3, 1, 2).float() / 255
    with torch.no_grad():
        expected = wgan.reward(before, env.canvas, targets).numpy()
    assert np.allclose(paid, expected, atol=1e-5)


def test_wgan_reward_trains_alongside_and_is_checkpointed(tmp_path, capsys):
    import torch

    config = _config(algo="as-ddpg", models="ground-truth", reward="wgan", total_steps=80, eval_interval=80, checkpoint_interval=80)
    first = LocalRuntime(config, tmp_path)
    row = first.run()
    wgan = first.kind.learned_reward()
    assert wgan.updates == first.updates > 0 and np.isfinite(row["wgan_distance"])
    assert first.agent.policy_learner.model.transition_reward == first.kind._wgan_planes_reward  # imagined steps use the same D
    assert first.env.unwrapped.wgan is wgan.wgan  # ... as the env's rewards do
    # Evaluations score the final canvases with the run's own discriminator, beside its score of the targets.
    scores = json.loads(sorted((tmp_path / "eval").glob("step_*.json"))[-1].read_text())
    with torch.no_grad():
        targets = torch.from_numpy(first.kind.images.test[:4]).permute(0, 3, 1, 2).float() / 255.0
        real = wgan.wgan.discriminator(targets, targets).mean()
    assert scores["discriminator_target"] == pytest.approx(float(real), abs=1e-5)
    assert scores["discriminator_gap"] == pytest.approx(scores["discriminator_target"] - scores["discriminator_final"], abs=1e-6)
    resumed = LocalRuntime(config.replace(total_steps=120), tmp_path, resume=True)
    for a, b in zip(wgan.wgan.discriminator.state_dict().values(), resumed.kind.learned_reward().wgan.discriminator.state_dict().values()):
        assert torch.equal(a, b)
    assert main(["eval", str(tmp_path), "--episodes", "2"]) == 0
    base = ["train", "--env", "afterstate_rl/PaintGym-v0", "--no-progress", "--run-dir", str(tmp_path / "bad")]
    assert main([*base, "--set", "reward=gan"]) == 2
    assert "reward='gan' is not one of l2, wgan" in capsys.readouterr().err
    assert main([*base, "--set", "wgan_target_tau=0.01"]) == 2  # the l2 reward has no discriminator
    assert "wgan_target_tau=0.01 would be ignored: it applies to reward: wgan only" in capsys.readouterr().err
    assert main([*base, "--set", "reward=wgan", "--set", "wgan_target_tau=0"]) == 2
    assert "wgan_target_tau=0.0 must be in (0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_wgan_rewards_come_from_a_polyak_target_discriminator():
    """Learning to Paint's form: D trains, a target D' ← τ·D + (1 − τ)·D' pays the rewards; τ 1
    is the online D."""
    import torch
    from afterstate_rl.envs.paint.wgan import WGANReward

    torch.manual_seed(0)
    fake, target = torch.rand(8, 3, 16, 16), torch.rand(8, 3, 16, 16)
    slow, online = WGANReward(target_tau=0.1), WGANReward(target_tau=1.0)
    online.load_state_dict(slow.state_dict())
    before = [p.clone() for p in slow.target.parameters()]
    slow.update(fake, target)
    online.update(fake, target)
    for b, d, t in zip(before, slow.discriminator.parameters(), slow.target.parameters()):
        assert torch.allclose(t, 0.9 * b + 0.1 * d, atol=1e-6)
    assert any(not torch.equal(t, d) for d, t in zip(slow.discriminator.parameters(), slow.target.parameters()))
    for d, t in zip(online.discriminator.parameters(), online.target.parameters()):
        assert torch.allclose(t, d, atol=1e-7)
    canvas = torch.rand(8, 3, 16, 16)
    with torch.no_grad():
        by_target = slow.target(canvas, target) - slow.target(fake, target)
    assert torch.allclose(slow.reward(fake, canvas, target), by_target, atol=1e-6)
    assert not torch.allclose(slow.reward(fake, canvas, target), online.reward(fake, canvas, target), atol=1e-6)
    again = WGANReward(target_tau=0.1)
    again.load_state_dict(slow.state_dict())  # the target is in the state: a resume pays the same rewards
    assert torch.allclose(again.reward(fake, canvas, target), slow.reward(fake, canvas, target), atol=1e-7)


def test_paint_run_stopped_mid_episode_and_resumed_is_the_run_never_stopped(tmp_path):
    """The canvases, targets, step counters and target RNG of the env are in the checkpoint."""
    changes = dict(algo="ddpg", eval_interval=60, checkpoint_interval=60, warmup_steps=20)
    LocalRuntime(_config(total_steps=120, **changes), tmp_path / "whole").run()
    LocalRuntime(_config(total_steps=60, **changes), tmp_path / "parts").run()  # 15 vector steps: mid-episode
    resumed = LocalRuntime(_config(total_steps=120, **changes), tmp_path / "parts", resume=True)
    assert resumed.exact_resume
    resumed.run()
    records = [json.loads((tmp_path / run / "eval" / "step_000000000120.json").read_text()) for run in ("whole", "parts")]
    assert records[0]["returns"] == records[1]["returns"]
    import pyarrow.parquet as pq

    rows = [[(r["env_step"], r["critic_loss"]) for r in pq.read_table(tmp_path / run / "metrics.parquet").to_pylist() if r["env_step"] > 60]
            for run in ("whole", "parts")]
    assert rows[0] == rows[1] and rows[0]


@pytest.mark.parametrize("algo", ["ddpg", "as-ddpg"])
def test_nothing_is_bootstrapped_past_the_last_stroke(algo):
    """The horizon is terminal: at the last step DDPG's target is the reward alone, and the
    afterstate value of a terminal afterstate is 0 (Q = f_rew + γ·V, so Q's target is r)."""
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners import Batch, build

    config = _config(algo=algo, models="ground-truth" if algo == "as-ddpg" else "learned", gamma=0.99)
    kind = task_kind(config.task)
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    env = kind.make_vector(4, 0)
    collector = kind.collector(env, 0)
    chunk = collector.collect(None, config.task.max_episode_steps)  # one whole episode per lane
    rows = chunk.rows
    last = rows["terminated"] == 1
    assert last.sum() == 4 and (rows["step"][last] == config.task.max_episode_steps - 1).all()
    replay = kind.storage(4)
    from afterstate_rl.replay import make_replay

    buffer = make_replay(replay, 100)
    buffer.add(chunk)
    batch = buffer.sample(64, np.random.default_rng(0)).to("cpu")
    target = agent.policy_learner.td_target(batch).detach()
    done = batch.terminated == 1
    assert done.any() and (~done).any()
    expected = batch.reward[done] if algo == "ddpg" else torch.zeros(int(done.sum()))
    assert torch.allclose(target[done], expected)
    assert not torch.allclose(target[~done], batch.reward[~done] if algo == "ddpg" else torch.zeros(int((~done).sum())))


def test_batchnorm_networks_act_and_bootstrap_per_sample():
    """The ResNet-18 encoders have BatchNorm: acting and targets are in eval mode, so a canvas's
    action and target do not depend on the other canvases in the batch; training stays in train mode."""
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners import Batch, build

    config = _config(algo="ddpg", encoder="resnet18", canvas_size=16, hidden_sizes=[16])
    kind = task_kind(config.task)
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    rng = np.random.default_rng(0)
    for _ in range(3):  # a few updates, so BatchNorm's running statistics are not the initial ones
        planes = torch.rand(8, *kind.obs_shape)
        agent.update(Batch(planes, torch.rand(8, kind.act_dim) * 2 - 1, torch.rand(8), torch.rand(8, *kind.obs_shape), torch.zeros(8)))
    a, b, c = (rng.uniform(0, 1, (1, *kind.obs_shape)).astype(np.float32) for _ in range(3))
    alone = agent.policy.act_deterministic(a)
    with_others = agent.policy.act_deterministic(np.concatenate([a, b, c]))
    np.testing.assert_allclose(with_others[:1], alone, rtol=1e-5, atol=1e-6)
    learner = agent.policy_learner
    batch = Batch(torch.from_numpy(np.concatenate([a, b])), torch.zeros(2, kind.act_dim), torch.zeros(2), torch.from_numpy(np.concatenate([a, c])), torch.zeros(2))
    other = Batch(batch.obs[:1], batch.action[:1], batch.reward[:1], batch.next_obs[:1], batch.terminated[:1])
    assert torch.allclose(learner.td_target(batch)[:1], learner.td_target(other), atol=1e-6)
    assert learner.actor.training and learner.critic.training and not learner.target_critic.training


@pytest.mark.parametrize("algo", ["ddpg", "as-ddpg"])
def test_every_agent_learns_the_current_wgan_reward(algo, tmp_path):
    """Learning to Paint recomputes the WGAN reward from the stored canvases at update time: the
    batch an agent learns from carries D's reward as D is now, not the one paid at collection."""
    config = _config(algo=algo, reward="wgan", wgan_target_tau=0.05, total_steps=80, eval_interval=80, checkpoint_interval=80)
    runtime = LocalRuntime(config, tmp_path)
    seen = []
    update = runtime.agent.update

    def spy(batch):
        with torch.no_grad():
            current = runtime.learned_reward.wgan.reward(batch.obs[:, :3], batch.next_obs[:, :3], batch.obs[:, 3:6])
        seen.append((batch.reward.clone(), current))
        return update(batch)

    runtime.agent.update = spy
    runtime.run()
    assert len(seen) == runtime.updates > 5
    for learned, current in seen:
        assert torch.allclose(learned, current, atol=1e-6)
    # ...and that is not what the replay stored: the discriminator moved since collection.
    stored = runtime.replay.sample(config.algo.batch_size, np.random.default_rng(0)).to("cpu")
    assert not torch.allclose(runtime.learned_reward.relabel(stored).reward, stored.reward, atol=1e-4)


def test_the_first_full_decoder_is_still_built_on_request():
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners import build

    config = _config(algo="as-ddpg", model_maps="full")
    kind = task_kind(config.task)
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    assert agent.model_learner.model.maps_at == "full"
    planes = torch.rand(4, *kind.obs_shape)
    nxt = agent.model_learner.model.next_obs(planes, torch.zeros(4, kind.act_dim))
    assert nxt.shape == planes.shape
    with pytest.raises(Exception, match="model_maps='full' would be ignored"):
        RunConfig.from_flat({"env": "Pendulum-v1", "model_maps": "full"})


def test_coordconv_is_a_convolution_over_the_input_with_coordinate_planes_appended():
    from afterstate_rl.learners.conv_networks import CoordConv2d
    from torch.nn import functional as F

    torch.manual_seed(0)
    conv = CoordConv2d(5 + 2, 8, 3, 2, 1)  # in_channels counts the two coordinate planes, as the weight does
    x = torch.rand(4, 5, 16, 16).contiguous(memory_format=torch.channels_last).requires_grad_(True)
    ys = torch.linspace(-1, 1, 16).view(1, 1, 16, 1).expand(4, 1, 16, 16)
    xs = torch.linspace(-1, 1, 16).view(1, 1, 1, 16).expand(4, 1, 16, 16)
    reference = F.conv2d(torch.cat([x, xs, ys], 1), conv.weight, conv.bias, 2, 1)
    out = conv(x)
    assert torch.allclose(out, reference, atol=1e-5)
    upstream = torch.randn_like(out)
    grads = torch.autograd.grad((out * upstream).sum(), [x, conv.weight, conv.bias])
    expected = torch.autograd.grad((reference * upstream).sum(), [x, conv.weight, conv.bias])
    for got, want in zip(grads, expected):
        assert torch.allclose(got, want, atol=1e-4)


def test_stroke_decoder_paints_one_colour_through_its_opacity_onto_the_canvas():
    from afterstate_rl.learners.paint_model import PaintWorldModel

    torch.manual_seed(0)
    model = PaintWorldModel((7, 16, 16), 13, episode_steps=10)
    planes = torch.rand(3, 7, 16, 16).contiguous(memory_format=torch.channels_last)
    planes[:, 6] = 0.3
    action = torch.rand(3, 13) * 2 - 1
    nxt = model.next_obs(planes, action)
    assert nxt.is_contiguous(memory_format=torch.channels_last)  # what the convolutions compute in
    assert torch.equal(nxt[:, 3:6], planes[:, 3:6]) and torch.allclose(nxt[:, 6], torch.full_like(nxt[:, 6], 0.4))
    # C₁ = C + A·(k − C): where the opacity is A, one colour k per stroke, whatever the canvas.
    hidden = model.stroke_in(torch.cat([torch.zeros(3, model.latent_dim), action], -1))
    colour = torch.sigmoid(model.stroke_colour(hidden))[:, :, None, None]
    opacity = (nxt[:, :3] - planes[:, :3]) / (colour - planes[:, :3])
    assert torch.allclose(opacity, opacity[:, :1].expand_as(opacity), atol=1e-3)
    blank = planes.clone()
    blank[:, :3] = 0.0
    assert torch.allclose(model.next_obs(blank, action)[:, :3], opacity[:, :1] * colour, atol=1e-4)
    # Several strokes per step: one opacity and one colour each, composited in order.
    model = PaintWorldModel((7, 16, 16), 2 * 13, episode_steps=10)
    action = torch.rand(3, 26) * 2 - 1
    hidden = model.stroke_in(torch.cat([torch.zeros(3, model.latent_dim), action], -1))
    colours = torch.sigmoid(model.stroke_colour(hidden))[:, :, None, None]
    opacities = torch.sigmoid(model.decoder(model.decoder_in(hidden).view(3, -1, model.cells, model.cells)))
    assert opacities.shape == (3, 2, 16, 16)
    first = planes[:, :3] * (1 - opacities[:, :1]) + opacities[:, :1] * colours[:, :3]
    expected = first * (1 - opacities[:, 1:]) + opacities[:, 1:] * colours[:, 3:]
    assert torch.allclose(model.next_obs(planes, action)[:, :3], expected, atol=1e-5)


def test_hybrid_cvae_loss_is_the_elbo_plus_the_reconstruction_of_what_imagination_predicts():
    from afterstate_rl.learners.paint_model import PaintWorldModel
    from torch.nn import functional as F

    torch.manual_seed(0)
    hybrid = PaintWorldModel((7, 16, 16), 13, episode_steps=10)
    elbo = PaintWorldModel((7, 16, 16), 13, episode_steps=10, objective="elbo")
    elbo.load_state_dict(hybrid.state_dict())
    planes, action = torch.rand(4, 7, 16, 16), torch.rand(4, 13) * 2 - 1
    after = planes.clone()
    after[:, :3] = torch.rand(4, 3, 16, 16)
    torch.manual_seed(1)
    loss, metrics = hybrid.loss(planes, action, torch.zeros(4), after)
    torch.manual_seed(1)  # the same posterior sample
    elbo_loss, elbo_metrics = elbo.loss(planes, action, torch.zeros(4), after)
    predicted = hybrid.next_obs(planes, action)[:, :3].clamp(1e-6, 1 - 1e-6)
    prediction_bce = F.binary_cross_entropy(predicted, after[:, :3], reduction="sum") / 4
    assert torch.allclose(loss, elbo_loss + prediction_bce, rtol=1e-5)
    assert torch.allclose(metrics["prediction_loss"], prediction_bce, rtol=1e-5) and "prediction_loss" not in elbo_metrics
    assert torch.allclose(metrics["canvas_mse"], elbo_metrics["canvas_mse"])
    assert torch.allclose(metrics["canvas_mse"], (hybrid.next_obs(planes, action)[:, :3] - after[:, :3]).pow(2).mean())
    with pytest.raises(ValueError, match="objective must be one of hybrid, elbo, got 'mse'"):
        PaintWorldModel((7, 16, 16), 13, episode_steps=10, objective="mse")


def test_hybrid_cvae_predicts_the_next_canvas_better_than_the_elbo_alone():
    """With the ELBO alone the decoder learns to read the stroke from z, which prediction (z = 0)
    does not have; the hybrid objective trains the prediction itself (benchmarks/paint/model.py)."""
    from afterstate_rl.replay import make_replay
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners.model_learner import ModelLearner
    from afterstate_rl.learners.paint_model import PaintWorldModel

    config = _config(algo="as-ddpg", canvas_size=16)
    kind = task_kind(config.task)
    chunk = kind.collector(kind.make_vector(8, 0), 0).collect(None, 40)
    replay = make_replay(kind.storage(8), len(chunk))
    replay.add(chunk)
    held = replay.sample(128, np.random.default_rng(1)).to("cpu")
    errors = {}
    for objective in ("elbo", "hybrid"):
        torch.manual_seed(0)
        model = PaintWorldModel(kind.obs_shape, kind.act_dim, config.task.max_episode_steps, objective=objective)
        learner, rng = ModelLearner(model, 1e-3), np.random.default_rng(0)
        for _ in range(150):
            learner.update(replay.sample(32, rng).to("cpu"))
        with torch.no_grad():
            errors[objective] = float((model.next_obs(held.obs, held.action)[:, :3] - held.next_obs[:, :3]).pow(2).mean())
    assert errors["hybrid"] < 0.8 * errors["elbo"], errors


def test_report_labels_elbo_trained_paint_models_and_reads_older_runs_as_elbo():
    from afterstate_rl.report import variant_label

    paint = {"algo": "as-ddpg", "env": "afterstate_rl/PaintGym-v0", "reward_in_actor": False}
    assert variant_label({**paint, "model_objective": "hybrid"}) == "AS-DDPG"
    assert variant_label({**paint, "model_objective": "elbo"}) == "AS-DDPG-ELBO"
    assert variant_label(paint) == "AS-DDPG-ELBO"  # a config.yaml from before model_objective existed
    assert variant_label({**paint, "models": "ground-truth"}) == "AS-DDPG-GT"  # no cVAE to train
    assert variant_label({"algo": "as-sac", "env": "Hopper-v5", "reward_in_actor": False}) == "AS-SAC"


def test_learned_reward_model_regresses_the_replayed_reward_and_is_what_imagination_returns(tmp_path):
    from afterstate_rl.learners.model_learner import ModelLearner

    from afterstate_rl.report import variant_label

    config = _config(algo="as-ddpg", reward_model="learned", total_steps=80, eval_interval=80, checkpoint_interval=80)
    runtime = LocalRuntime(config, tmp_path)
    runtime.run()
    model = runtime.agent.model_learner.model
    assert model.reward_net is not None
    batch = runtime.replay.sample(16, np.random.default_rng(0)).to("cpu")
    with torch.no_grad():
        next_obs, imagined = model.step(batch.obs, batch.action)
        assert torch.allclose(imagined, model.reward_net(batch.obs, batch.action)[0])
        assert not torch.allclose(imagined, model.transition_reward(batch.obs, next_obs), atol=1e-4)
    # The reward head learns: repeated steps on one batch drive its MSE down.
    learner = ModelLearner(model, 1e-3, "cpu")
    first = float(learner.update(batch)["reward_loss"])
    for _ in range(30):
        last = float(learner.update(batch)["reward_loss"])
    assert last < 0.5 * first
    assert variant_label({"algo": "as-ddpg", "reward_model": "learned", "reward_in_actor": True}) == "AS-DDPG-AR-RewardNet"
    with pytest.raises(Exception, match="reward_model='learned' would be ignored"):
        RunConfig.from_flat({**PAINT, "algo": "ddpg", "reward_model": "learned"})


def test_the_papers_cvae_has_the_layers_of_its_listing_at_128():
    """Appendix D.3's listing at 128×128 with 5 strokes: the encoder's flattened features, the
    stroke embedding, q's heads and the decoder to every pixel."""
    from afterstate_rl.learners.paint_model import PaperPaintWorldModel

    model = PaperPaintWorldModel((7, 128, 128), 65, episode_steps=50)
    convs = [m for m in model.encoder if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size) for c in convs] == [(3, 16, (5, 5)), (16, 32, (5, 5)), (32, 64, (3, 3)), (64, 64, (3, 3))]
    linears = lambda m: [(l.in_features, l.out_features) for l in m.modules() if isinstance(l, torch.nn.Linear)]  # noqa: E731
    assert linears(model.encoder_mlp) == [(50176, 256), (256, 128)]
    assert linears(model.stroke_embedding) == [(65, 32)]
    assert linears(model.posterior_mean) == linears(model.posterior_log_var) == [(160, 64), (64, 32)]
    assert linears(model.decoder) == [(64, 64), (64, 128), (128, 256), (256, 49152)]
    assert sum(isinstance(m, torch.nn.BatchNorm1d) for m in model.decoder.modules()) == 3


def test_the_papers_cvae_predicts_from_the_posterior_mean_and_its_loss_is_bce_plus_kl():
    from afterstate_rl.learners.paint_model import PaperPaintWorldModel
    from torch.nn import functional as F

    torch.manual_seed(0)
    model = PaperPaintWorldModel((7, 32, 32), 13, episode_steps=10)
    planes, action = torch.rand(4, 7, 32, 32), (torch.rand(4, 13) * 2 - 1).requires_grad_(True)
    planes[:, 6] = 0.3
    model.loss(planes, action.detach(), torch.zeros(4), planes)  # a training step's batch statistics reach the running ones
    nxt = model.next_obs(planes, action)
    assert model.training  # prediction uses the running statistics and leaves the mode as it was
    assert torch.equal(nxt[:, 3:6], planes[:, 3:6]) and torch.allclose(nxt[:, 6], torch.full_like(nxt[:, 6], 0.4))
    assert torch.allclose(nxt, model.next_obs(planes, action)), "f_trans is deterministic"
    assert torch.allclose(model.next_obs(planes[:1], action[:1]), nxt[:1], atol=1e-6), "one sample does not depend on its batch"
    (grad,) = torch.autograd.grad(nxt[:, :3].sum(), action)
    assert grad.abs().sum() > 0, "f_trans is differentiable in the stroke"
    # The canvas reaches the prediction only through q's mean.
    model.eval()
    mean, log_var = model.posterior_params(planes[:, :3], action)
    assert torch.allclose(model.decode(mean, torch.zeros_like(planes[:, :3]), action), nxt[:, :3], atol=1e-6)
    model.train()
    after = planes.clone()
    after[:, :3] = torch.rand(4, 3, 32, 32)
    torch.manual_seed(1)
    loss, metrics = model.loss(planes, action.detach(), torch.zeros(4), after)
    torch.manual_seed(1)
    mean, log_var = model.posterior_params(planes[:, :3], action.detach())
    z = mean + torch.randn_like(mean) * (0.5 * log_var).exp()
    bce = F.binary_cross_entropy(model.decode(z, planes[:, :3], action.detach()).clamp(1e-6, 1 - 1e-6), after[:, :3], reduction="sum") / 4
    kl = 0.5 * (mean.pow(2) + log_var.exp() - 1 - log_var).sum() / 4
    assert torch.allclose(loss, bce + kl, rtol=1e-4) and torch.allclose(metrics["kl"], kl, rtol=1e-4)
    with pytest.raises(ValueError, match=r"needs PaintGym planes \(7, S, S\) with S >= 20, got \(7, 16, 16\)"):
        PaperPaintWorldModel((7, 16, 16), 13, episode_steps=10)


def test_model_maps_mlp_trains_the_papers_cvae_and_it_learns_the_next_canvas(tmp_path):
    from afterstate_rl.report import variant_label
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners import build
    from afterstate_rl.learners.paint_model import PaperPaintWorldModel
    from afterstate_rl.replay import make_replay

    config = _config(algo="as-ddpg", model_maps="mlp", model_objective="elbo")
    kind = task_kind(config.task)
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    assert isinstance(agent.model_learner.model, PaperPaintWorldModel) and agent.model_learner.model.objective == "elbo"
    chunk = kind.collector(kind.make_vector(8, 0), 0).collect(None, 40)
    replay = make_replay(kind.storage(8), len(chunk))
    replay.add(chunk)
    held = replay.sample(128, np.random.default_rng(1)).to("cpu")
    model, rng = agent.model_learner.model, np.random.default_rng(0)

    def error() -> float:
        with torch.no_grad():
            return float((model.next_obs(held.obs, held.action)[:, :3] - held.next_obs[:, :3]).pow(2).mean())

    before = error()
    for _ in range(60):
        agent.model_learner.update(replay.sample(32, rng).to("cpu"))
    assert error() < 0.5 * before, (before, error())
    runtime = LocalRuntime(config.replace(total_steps=80, eval_interval=80, checkpoint_interval=80), tmp_path)
    runtime.run()
    assert runtime.updates > 0
    paper = {"algo": "as-ddpg", "env": "afterstate_rl/PaintGym-v0", "model_maps": "mlp", "model_objective": "elbo", "reward_model": "learned"}
    assert variant_label(paper) == "AS-DDPG-RewardNet-ELBO-D3Decoder"
