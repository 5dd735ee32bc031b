"""RecSim (appendix C) and the DQN family: the user model, its vector env, the candidate task
kind, DQN / AS-DQN targets and acting, configs, and runs through both runtimes."""

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from afterstate_rl.cli import main
from afterstate_rl.run import RunConfig
from afterstate_rl.run.config import ConfigError
from afterstate_rl.envs import RecSimParams, TaskConfig, recsim, task_kind
from afterstate_rl.envs.kinds import greedy_affinity
from afterstate_rl.learners import AlgoConfig, Batch, build, make_policy
from afterstate_rl.learners.candidate_learner import pairs, split
from conftest import as_sets

ENV = recsim.ENV_ID
# A few thousand steps of a DQN-family run: small nets, the short RecSim episodes as they are.
RECSIM_TINY = {"env": ENV, "num_envs": 4, "warmup_steps": 200, "batch_size": 32, "hidden_sizes": [32, 16], "eval_episodes": 8,
               "eval_interval": 400, "log_interval": 200, "checkpoint_interval": 400, "buffer_size": 5000, "progress": False,
               "updates_per_step": 0.25, "catalogue_size": 100, "epsilon_decay_updates": 100}


def users(n: int = 1, **params) -> recsim.RecSimVectorEnv:
    env = recsim.RecSimVectorEnv(n, recsim.RecSimParams(**params))
    env.reset(seed=0)
    return env


# ----- the user model ----------------------------------------------------------------------
def test_gymnasium_env_checker_passes_and_the_layout_is_documented():
    env = gym.make(ENV, categories=4, candidates=3, catalogue_size=50)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (4 + 3 * 4,) and env.action_space == gym.spaces.Discrete(3)
    user, items = recsim.split_observation(obs, 3, 4)
    inner = env.unwrapped._users
    assert np.array_equal(user, inner.interest[0]) and np.array_equal(items, inner.catalogue.items[inner.offered[0]])


def test_click_probability_is_the_logit_of_score_against_skip():
    env = users(40_000, categories=3, candidates=2, catalogue_size=10, score_skip=0.4)
    env.interest[:] = [0.5, -0.2, 0.9]
    env.offered[:] = [3, 7]
    item = env.catalogue.items[3]
    clicks = env.step(np.zeros(40_000, np.int64))[1]
    expected = 1.0 / (1.0 + np.exp(0.4 - float(np.dot([0.5, -0.2, 0.9], item))))
    assert clicks.mean() == pytest.approx(expected, abs=0.01)
    assert set(np.unique(clicks)) == {0.0, 1.0}


def test_a_click_moves_the_whole_interest_by_delta_towards_with_the_affinity_probability():
    """C.1's update: Δ(e_u) = (−y|e_u| + y)(1 − e_u) on every category, one direction per click."""
    env = users(40_000, categories=3, candidates=2, catalogue_size=10, interest_step=0.3, score_skip=-20.0)  # every item clicked
    start = np.array([0.2, -0.5, 0.4], np.float32)
    env.interest[:] = start
    env.offered[:] = [4, 5]
    item = env.catalogue.items[4]
    env.step(np.zeros(40_000, np.int64))
    delta = (-0.3 * np.abs(start) + 0.3) * (1.0 - start)
    moved = env.interest - start
    assert np.allclose(np.abs(moved), delta, atol=1e-6)
    assert np.all(np.sign(moved) == np.sign(moved[:, :1]))  # all categories the same way
    towards = np.clip((float(start @ item) + 1.0) / 2.0, 0.0, 1.0)
    assert (moved[:, 0] > 0).mean() == pytest.approx(towards, abs=0.01)


def test_a_click_moves_only_the_items_category_under_the_masked_update():
    env = users(40_000, categories=3, candidates=2, catalogue_size=10, interest_step=0.3, score_skip=-20.0,
                interest_update="category")
    start = np.array([0.2, -0.5, 0.4], np.float32)
    env.interest[:] = start
    env.offered[:] = [4, 5]
    item, category = env.catalogue.items[4], env.catalogue.categories[4]
    env.step(np.zeros(40_000, np.int64))
    delta = (-0.3 * abs(start[category]) + 0.3) * (1.0 - start[category])
    moved = env.interest[:, category] - start[category]
    assert np.allclose(np.abs(moved), delta, atol=1e-6)
    others = [c for c in range(3) if c != category]
    assert np.array_equal(env.interest[:, others], np.broadcast_to(start[others], (40_000, 2)))
    towards = np.clip((float(start @ item) + 1.0) / 2.0, 0.0, 1.0)
    assert (moved > 0).mean() == pytest.approx(towards, abs=0.01)


def test_interest_stays_clipped_and_skips_leave_it_unchanged():
    env = users(5_000, categories=2, candidates=2, catalogue_size=10, interest_step=1.0, score_skip=20.0)  # every item skipped
    before = env.interest.copy()
    env.step(np.zeros(5_000, np.int64))
    assert np.array_equal(env.interest, before)
    env = users(5_000, categories=2, candidates=2, catalogue_size=10, interest_step=1.0, score_skip=-20.0)
    for _ in range(10):
        env.step(np.zeros(5_000, np.int64))
        assert env.interest.min() >= -1.0 and env.interest.max() <= 1.0


@pytest.mark.parametrize("candidates, catalogue", [(5, 100), (10, 40)])  # redrawn repeats, and the dense K smallest keys
def test_candidates_are_k_distinct_items_drawn_uniformly(candidates, catalogue):
    env = users(20_000, categories=3, candidates=candidates, catalogue_size=catalogue)
    ordered = np.sort(env.offered, 1)
    assert (ordered[:, 1:] != ordered[:, :-1]).all() and env.offered.min() >= 0 and env.offered.max() < catalogue
    counts = np.bincount(env.offered.ravel(), minlength=catalogue)
    expected = 20_000 * candidates / catalogue
    assert np.abs(counts - expected).max() < 5 * np.sqrt(expected)
    first = np.bincount(env.offered[:, 0], minlength=catalogue)  # each position is uniform too
    assert np.abs(first - 20_000 / catalogue).max() < 5 * np.sqrt(20_000 / catalogue)


def test_candidates_are_distinct_items_and_episodes_end_by_time_limit_after_20_steps():
    env = users(64, categories=4, candidates=8, catalogue_size=8)  # K = M: every item, once each
    assert (np.sort(env.offered, 1) == np.arange(8)).all()
    for t in range(1, recsim.EPISODE_STEPS + 1):
        obs, _, terminated, truncated, info = env.step(np.zeros(64, np.int64))
        assert not terminated.any()
        assert truncated.all() == (t == recsim.EPISODE_STEPS)
    assert info["_final_obs"].all() and info["final_obs"].shape == obs.shape
    assert (env.elapsed == 0).all()  # the same-step autoreset started new users


def test_seeding_reproduces_users_catalogue_and_clicks():
    def rollout(seed: int, catalogue_seed: int = 0) -> tuple:
        env = recsim.RecSimVectorEnv(8, recsim.RecSimParams(catalogue_size=50), catalogue_seed)
        obs = [env.reset(seed=seed)[0]]
        clicks = []
        for t in range(30):
            o, r, *_ = env.step(np.full(8, t % 10))
            obs.append(o)
            clicks.append(r)
        return np.stack(obs), np.stack(clicks)

    a, b = rollout(3), rollout(3)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(rollout(4)[0], a[0])
    assert not np.array_equal(rollout(3, catalogue_seed=1)[0][0], a[0][0])


@pytest.mark.parametrize("params, message", [
    ({"candidates": 20, "catalogue_size": 10}, "candidates=20 is larger than the catalogue (catalogue_size=10)"),
    ({"categories": 0}, "categories (n) must be >= 1, got 0"),
    ({"interest_step": 1.5}, "interest_step (y) must be in [0, 1], got 1.5"),
    ({"interest_update": "topic"}, "interest_update='topic' is not one of whole, category"),
    ({"interest_step": -0.1}, "interest_step (y) must be in [0, 1], got -0.1"),
])
def test_bad_user_model_parameters_are_refused_naming_the_value(params, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[").replace("]", r"\]")):
        recsim.RecSimParams(**params)
    with pytest.raises(ConfigError, match="must be|larger than|is not one of"):  # the same check, before any work, from a run config
        RunConfig.from_flat({"env": ENV, "algo": "dqn", **params})


@pytest.mark.parametrize("action", [-1, 10, 2.5])
def test_an_action_outside_the_candidate_set_is_refused_naming_it(action):
    env = users(3)
    with pytest.raises(recsim.InvalidRecommendationError, match=f"{action}.*0..9"):
        env.step(np.array([0, action, 1]))


def test_the_batched_users_follow_the_same_model_as_one_user_envs():
    """Statistically the same env: the mean clicks of the greedy oracle and of random choices."""
    params = recsim.RecSimParams(catalogue_size=200)
    greedy = greedy_affinity(params.candidates, params.categories)
    from afterstate_rl.envs.kinds import evaluate_vector

    batched = evaluate_vector(greedy, recsim.RecSimVectorEnv(512, params), 0).mean()
    single = gym.vector.SyncVectorEnv([lambda: gym.make(ENV, catalogue_size=200) for _ in range(512)],
                                      autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    assert evaluate_vector(greedy, single, 0).mean() == pytest.approx(batched, abs=0.35)


# ----- the task kind -------------------------------------------------------------------------
def test_collector_stores_the_chosen_items_representation_and_the_last_observation_at_episode_ends():
    kind = task_kind(TaskConfig(env=ENV, recsim=RecSimParams(catalogue_size=100)), seed=0)
    assert kind.obs_shape == (110,) and kind.act_dim == 10 and kind.spec.candidates == (10, 10)
    collector = kind.collector(kind.make_vector(4, 0), 0)
    chunk = collector.collect(None, recsim.EPISODE_STEPS)
    rows = chunk.rows
    _, items = recsim.split_observation(rows["obs"], 10, 10)
    matches = (np.abs(items - rows["action"][:, None, :]).sum(2) < 1e-6).sum(1)
    assert (matches >= 1).all()  # each stored action is one of its state's candidates
    last = slice(len(chunk) - 4, len(chunk))
    user_before, user_after = rows["obs"][last, :10], rows["next_obs"][last, :10]
    moved = np.abs(user_after - user_before).sum(1)
    assert ((moved > 0) <= (rows["reward"][last] > 0)).all()  # s₁ of a last step is that user's, not a new one's
    assert len(collector.pop_returns()) == 4


def test_evaluation_reports_the_oracle_and_random_references_on_the_same_users():
    kind = task_kind(TaskConfig(env=ENV), seed=0)
    env = kind.make_eval_env(200, 7)
    params = kind.params
    evaluation = kind.evaluate(greedy_affinity(params.candidates, params.categories), env, 7)
    assert evaluation.metrics["greedy_return"] == pytest.approx(evaluation.returns.mean(), abs=0.5)
    assert evaluation.metrics["random_return"] < evaluation.metrics["greedy_return"] - 2.0


# ----- the DQN family ----------------------------------------------------------------------
def _agent(algo: str, **changes):
    kind = task_kind(TaskConfig(env=ENV, recsim=RecSimParams(catalogue_size=100)), seed=0)
    config = AlgoConfig(algo=algo, hidden_sizes=(32, 16), model_hidden=32, **changes)
    agent = build(config, kind.obs_shape, kind.act_dim, kind.spec)
    batch = Batch.from_mapping(kind.collector(kind.make_vector(64, 0), 0).collect(None, 1).rows).to("cpu")
    return kind, config, agent, batch


def _perturb(module: torch.nn.Module) -> None:
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn_like(p))


@pytest.mark.parametrize("double_q", [False, True])
def test_dqn_target_is_the_greedy_bootstrap_over_next_candidates(double_q):
    torch.manual_seed(0)
    _, config, agent, batch = _agent("dqn", double_q=double_q)
    learner = agent.policy_learner
    _perturb(learner.target_net)  # online and target differ, so Double DQN's choice matters
    user, items = split(batch.next_obs, (10, 10))
    with torch.no_grad():
        online = torch.stack([learner.net(torch.cat([user, items[:, k]], 1)).squeeze(1) for k in range(10)], 1)
        target = torch.stack([learner.target_net(torch.cat([user, items[:, k]], 1)).squeeze(1) for k in range(10)], 1)
    pick = online.argmax(1) if double_q else target.argmax(1)
    expected = batch.reward + config.gamma * (1 - batch.terminated) * target.gather(1, pick[:, None]).squeeze(1)
    y, next_q = learner.td_target(batch)
    assert torch.allclose(y, expected, atol=1e-5) and torch.allclose(next_q, online, atol=1e-5)
    if double_q:
        assert not torch.equal(online.argmax(1), target.argmax(1))  # the test compares two different rules


@pytest.mark.parametrize("critic_input", ["afterstate", "state-afterstate", "latent", "state-latent"])
def test_as_dqn_target_is_eq2_with_the_greedy_afterstate_action(critic_input):
    torch.manual_seed(0)
    _, config, agent, batch = _agent("as-dqn", critic_input=critic_input, double_q=True)
    learner, model = agent.policy_learner, agent.policy_learner.model
    agent.model_learner.update(batch)  # running statistics away from their initial values
    _perturb(learner.target_net)
    user, items = split(batch.next_obs, (10, 10))
    rewards, online, target = [], [], []
    with torch.no_grad():
        for k in range(10):
            next_user, reward = model.step(user, items[:, k])
            z = model.latent(user, items[:, k])
            x = {"afterstate": next_user, "state-afterstate": torch.cat([user, next_user], 1), "latent": z,
                 "state-latent": torch.cat([user, z], 1)}[critic_input]
            rewards.append(reward)
            online.append(reward + config.gamma * learner.net(x).squeeze(1))
            target.append(learner.target_net(x).squeeze(1))
    rewards, online, target = torch.stack(rewards, 1), torch.stack(online, 1), torch.stack(target, 1)
    pick = online.argmax(1)[:, None]
    expected = (1 - batch.terminated) * (rewards.gather(1, pick).squeeze(1) + config.gamma * target.gather(1, pick).squeeze(1))
    y, next_q = learner.td_target(batch)
    assert torch.allclose(y, expected, atol=1e-5) and torch.allclose(next_q, online, atol=1e-5)
    metrics = agent.update(batch)
    assert {"critic_loss", "q_std", "reward_loss", "dynamics_loss", "epsilon"} <= set(metrics)


@pytest.mark.parametrize("target", ["delta", "next_state"])
def test_as_dqn_model_predicts_the_next_user_in_the_form_dynamics_target_names(target):
    """next_state (D.2's form): the decoder's output is the normalised u₁ itself, not Δu; the
    model step still returns u₁, and the report labels the run AS-DQN-NextState."""
    from afterstate_rl.learners.algorithms import algorithm_spec

    torch.manual_seed(0)
    _, config, agent, batch = _agent("as-dqn", critic_input="afterstate", dynamics_target=target)
    core = agent.model_learner.model.core
    assert core.target == target
    for _ in range(300):
        agent.model_learner.update(batch)
    user, next_user = split(batch.obs, (10, 10))[0], split(batch.next_obs, (10, 10))[0]
    with torch.no_grad():
        predicted, _ = core.step(user, batch.action)
        raw = core.dynamics(core._inputs(user, batch.action))
    error = (predicted - next_user).abs().mean()
    assert error < 0.25 * (next_user - next_user.mean(0)).abs().mean()  # either form predicts u₁ once fitted
    as_next = core.obs_norm.normalize(next_user)
    as_delta = core.delta_norm.normalize(next_user - user)
    fitted, other = (as_next, as_delta) if target == "next_state" else (as_delta, as_next)
    assert (raw - fitted).abs().mean() < 0.5 * (raw - other).abs().mean()  # the decoder's output is the named form
    spec = algorithm_spec("as-dqn")
    settings = {"critic_input": "afterstate", "dynamics_target": target, "double_q": False}.__getitem__
    assert spec.label(spec, settings, ENV) == ("AS-DQN-NextState" if target == "next_state" else "AS-DQN")


def test_epsilon_greedy_acting_and_its_schedule_travel_with_the_weights():
    torch.manual_seed(0)
    kind, config, agent, batch = _agent("as-dqn", critic_input="afterstate", epsilon_start=1.0, epsilon_final=0.1,
                                        epsilon_decay_updates=4)
    learner, policy = agent.policy_learner, agent.policy
    obs = np.repeat(batch.obs[:1].numpy(), 4000, 0)
    greedy = policy.act_deterministic(obs[:1])[0]
    assert (policy.act_deterministic(obs) == greedy).all()
    chosen = policy.act(obs)
    assert np.bincount(chosen, minlength=10).min() > 300  # ε = 1 before any update: uniform
    for _ in range(2):
        agent.update(batch)
    assert float(learner.scorer.epsilon) == pytest.approx(1.0 - 0.9 * 2 / 4)
    for _ in range(4):
        agent.update(batch)
    assert float(learner.scorer.epsilon) == pytest.approx(0.1)
    # An env worker's copy (the Ray path) loads the published weights: the same choices, the same ε.
    worker = make_policy(config, kind.obs_shape, kind.act_dim, kind.spec)
    worker.actor.load_state_dict(learner.weights())
    assert float(worker.actor.epsilon) == pytest.approx(0.1)
    greedy_now = policy.act_deterministic(obs[:1])[0]
    assert np.array_equal(worker.act_deterministic(batch.obs.numpy()), policy.act_deterministic(batch.obs.numpy()))
    explored = worker.act(obs)
    assert (explored != greedy_now).mean() == pytest.approx(0.1 * 9 / 10, abs=0.02)


def test_pairs_keep_each_user_with_its_own_candidates():
    obs = torch.arange(2 * 7, dtype=torch.float32).reshape(2, 7)  # U = 1, K = 3, d = 2
    user, items = split(obs, (3, 2))
    flat_user, flat_items = pairs(user, items)
    assert flat_user.squeeze(1).tolist() == [0, 0, 0, 7, 7, 7]
    assert flat_items[3].tolist() == [8, 9] and flat_items[2].tolist() == [5, 6]


# ----- configs -----------------------------------------------------------------------------
@pytest.mark.parametrize("flat, message", [
    ({"env": ENV, "algo": "sac"}, "algo='sac' needs continuous actions; env='afterstate_rl/RecSim-v0' offers candidate items"),
    ({"env": "Pendulum-v1", "algo": "dqn"}, "algo='dqn' chooses among candidate items; env='Pendulum-v1' has continuous actions"),
    ({"env": "Pendulum-v1", "algo": "sac", "epsilon_final": 0.2}, "epsilon_final=0.2 would be ignored"),
    ({"env": ENV, "algo": "dqn", "actor_lr": 1e-4}, "actor_lr=0.0001 would be ignored"),
    ({"env": ENV, "algo": "dqn", "exploration_noise": 0.3}, "exploration_noise=0.3 would be ignored"),
    ({"env": "Pendulum-v1", "algo": "sac", "candidates": 5}, "candidates=5 would be ignored"),
    ({"env": ENV, "algo": "as-dqn", "models": "ground-truth"}, "needs exact models"),
    ({"env": ENV, "algo": "dqn", "max_episode_steps": 50}, "RecSim episodes are 20 steps"),
    ({"env": ENV, "algo": "dqn", "epsilon_start": 1.5}, "epsilon_start must be in"),
    ({"env": ENV, "algo": "as-dqn", "reward_in_actor": True}, "reward_in_actor=True would be ignored"),
])
def test_run_configs_that_do_not_fit_recsim_are_refused(flat, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        RunConfig.from_flat(flat)


def test_the_paper_preset_keeps_table_4():
    from afterstate_rl.run.config import read_yaml_config
    from pathlib import Path

    config = RunConfig.from_flat(read_yaml_config(Path(__file__).parents[2] / "configs" / "recsim.yaml"))
    assert (config.runtime.total_steps, config.task.num_envs, config.algo.batch_size, config.algo.critic_lr, config.algo.gamma,
            config.runtime.buffer_size, config.algo.hidden_sizes) == (1_000_000, 16, 256, 1e-3, 0.99, 500_000, (128, 64))


# ----- runs --------------------------------------------------------------------------------
@pytest.mark.parametrize("algo, extra", [("dqn", {}), ("as-dqn", {"critic_input": "latent", "model_hidden": 32}),
                                         ("as-dqn", {"dynamics_target": "next_state", "model_hidden": 32})])
def test_a_recsim_run_trains_logs_fig7_metrics_and_resumes_exactly(algo, extra, tmp_path):
    flat = {**RECSIM_TINY, **extra}
    whole, split_run = tmp_path / "whole", tmp_path / "split"
    assert main(["train", "--algo", algo, "--steps", "1200", "--run-dir", str(whole), *as_sets(flat)]) == 0
    assert main(["train", "--algo", algo, "--steps", "800", "--run-dir", str(split_run), *as_sets(flat)]) == 0
    assert main(["train", "--resume", str(split_run), "--steps", "1200"]) == 0
    rows = pq.read_table(whole / "metrics.parquet").to_pylist()
    trained = [r for r in rows if r.get("q_std") is not None]
    assert trained and all(r["q_std"] >= 0 for r in trained)
    if algo == "as-dqn":
        assert all(r["reward_loss"] is not None for r in trained)
    final = json.loads((whole / "eval" / "step_000000001200.json").read_text())
    assert {"greedy_return", "random_return"} <= set(final)
    resumed = json.loads((split_run / "eval" / "step_000000001200.json").read_text())
    assert resumed["returns"] == final["returns"]  # the envs, ε and replay all continue where they stopped
    assert main(["eval", str(whole), "--episodes", "4"]) == 0


@pytest.mark.slow
def test_dqn_and_as_dqn_beat_the_random_recommender(tmp_path):
    """Learning, 2 seeds of 30K env steps each (the 4-seed comparison is configs/sweeps/recsim-cpu.yaml)."""
    flat = {**RECSIM_TINY, "num_envs": 16, "batch_size": 128, "hidden_sizes": [128, 64], "updates_per_step": 0.0625,
            "warmup_steps": 2000, "catalogue_size": 1000, "epsilon_decay_updates": 1000, "eval_episodes": 100,
            "eval_interval": 10_000, "checkpoint_interval": 30_000}
    for algo, extra in (("dqn", {}), ("as-dqn", {"critic_input": "afterstate"})):
        for seed in (0, 1):
            run = tmp_path / f"{algo}-{seed}"
            assert main(["train", "--algo", algo, "--steps", "30000", "--seed", str(seed), "--run-dir", str(run), *as_sets({**flat, **extra})]) == 0
            final = json.loads((run / "eval" / "step_000000030000.json").read_text())
            assert final["mean"] > final["random_return"] + 2.0, (algo, seed, final["mean"], final["random_return"])


@pytest.mark.slow
def test_dqn_and_as_dqn_through_the_ray_runtime(ray_local, tmp_path):
    for algo, extra in (("dqn", {}), ("as-dqn", {"critic_input": "afterstate", "model_hidden": 32})):
        run = tmp_path / algo
        flat = {**RECSIM_TINY, **extra, "runtime": "ray", "num_workers": 2, "chunk_size": 32, "sample_batches": 2, "publish_every": 20}
        assert main(["train", "--algo", algo, "--steps", "1600", "--run-dir", str(run), *as_sets(flat)]) == 0
        rows = pq.read_table(run / "metrics.parquet").to_pylist()
        assert rows[-1]["env_step"] >= 1600 and rows[-1]["eval_return"] is not None
        assert any(r.get("q_std") is not None for r in rows)
        assert main(["eval", str(run), "--episodes", "4"]) == 0


@pytest.mark.parametrize("episode_end", ["truncate", "terminate"])
def test_the_twentieth_step_ends_the_episode_as_episode_end_says(episode_end):
    """truncate: a time limit (bootstrapped through); terminate: a terminal step. Either way the
    last observation is in final_obs and a new user follows; the collector stores the flag."""
    params = RecSimParams(catalogue_size=100, episode_end=episode_end)
    env = recsim.RecSimVectorEnv(3, params)
    env.reset(seed=0)
    for step in range(1, recsim.EPISODE_STEPS + 1):
        obs, _, terminated, truncated, info = env.step(np.zeros(3, np.int64))
        ended = step == recsim.EPISODE_STEPS
        assert terminated.tolist() == [ended and episode_end == "terminate"] * 3
        assert truncated.tolist() == [ended and episode_end == "truncate"] * 3
    assert not np.array_equal(info["final_obs"], obs)  # the next user, not the last observation
    kind = task_kind(TaskConfig(env=ENV, recsim=params), seed=0)
    rows = kind.collector(kind.make_vector(2, 0), 0).collect(None, recsim.EPISODE_STEPS).rows
    assert rows["terminated"].reshape(-1, 2)[:, 0].tolist() == [0.0] * 19 + [float(episode_end == "terminate")]


def test_a_report_labels_the_recsim_settings_that_change_the_problem():
    """Runs of one algorithm on RecSim with another episode end or interest update are other
    columns, not more seeds of the default's."""
    from afterstate_rl.report import variant_label

    assert variant_label({"algo": "dqn", "env": ENV}) == "DQN"
    assert variant_label({"algo": "dqn", "env": ENV, "episode_end": "terminate"}) == "DQN-Terminal"
    assert variant_label({"algo": "as-dqn", "critic_input": "afterstate", "env": ENV, "interest_update": "category", "episode_end": "terminate"}) == "AS-DQN-CategoryMask-Terminal"
    assert variant_label({"algo": "as-dqn", "critic_input": "afterstate", "env": ENV, "interest_update": "whole", "episode_end": "truncate"}) == "AS-DQN"
    assert variant_label({"algo": "dqn", "env": ENV, "interest_step": 1.0, "catalogue_size": 500}) == "DQN-M500-y1"
    assert variant_label({"algo": "dqn", "env": ENV, "interest_step": 0.1}) == "DQN"
    # Every recsim key is named in a label when it is away from its default.
    import dataclasses

    keys = {f.name for f in dataclasses.fields(RecSimParams)}
    assert keys == set(recsim.VALUE_LABELS) | {"interest_update", "episode_end"}
