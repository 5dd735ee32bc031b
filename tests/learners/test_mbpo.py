"""MBPO and MBPO + AS: the ensemble, its elites and variance bounds, the rollout-length
schedule, branched rollouts and their termination, the real/model mix, and tiny runs end to end."""

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from afterstate_rl.run.checkpoint import latest_checkpoint, list_checkpoints
from afterstate_rl.run.config import ConfigError, RunConfig
from afterstate_rl.replay.buffer import ReplayBuffer, transition_fields
from afterstate_rl.envs import Chunk, task_spec
from afterstate_rl.learners import AlgoConfig, Batch, MBPOAgent, build
from afterstate_rl.learners.mbpo import (
    ROLLOUT_SCHEDULES,
    mixed_batch,
    model_buffer_capacity,
    rollout_length,
    rollout_schedule,
)
from afterstate_rl.learners.mbpo_model import EnsembleLearner, GaussianEnsemble
from conftest import applicable
from conftest import as_sets as sets

from afterstate_rl.cli import main

HOPPER_OBS, HOPPER_ACT = 11, 3
# MBPO cut to a few hundred steps: small ensemble and rollouts, a fit every 100 steps, k 1 -> 3 over epochs 0 -> 2 of 100 steps.
TINY_MBPO = {"ensemble_hidden": 32, "rollout_batch_size": 100, "model_train_every": 100, "model_max_epochs": 5,
             "epoch_length": 100, "rollout_schedule": [0, 2, 1, 3]}


def toy_data(n: int, obs_dim: int = 3, act_dim: int = 1, seed: int = 0):
    """Linear dynamics s₁ = s + 0.1·A[s, a] and a linear reward: something an MLP learns in a few epochs."""
    g = torch.Generator().manual_seed(seed)
    obs, action = torch.randn(n, obs_dim, generator=g), torch.rand(n, act_dim, generator=g) * 2 - 1
    mix = torch.randn(obs_dim + act_dim, obs_dim, generator=g)
    next_obs = obs + 0.1 * torch.cat([obs, action], 1) @ mix
    return obs, action, 0.5 * obs.sum(1) - action[:, 0], next_obs


def test_fit_picks_the_members_with_the_lowest_holdout_error():
    torch.manual_seed(0)
    model = GaussianEnsemble(3, 1, members=7, elites=5, hidden=32)
    untrained = torch.tensor([2, 5])
    mask = torch.ones(7, 1, 1)
    mask[untrained] = 0.0
    for layer in model.layers():  # members 2 and 5 never learn: they must not become elites
        layer.weight.register_hook(lambda g: g * mask)
        layer.bias.register_hook(lambda g: g * mask)
    learner = EnsembleLearner(model, lr=3e-3, max_epochs=12)
    metrics = learner.fit(*toy_data(1000))
    elites = set(model.elite_idx.tolist())
    assert len(elites) == 5 and not elites & set(untrained.tolist())
    assert set(torch.argsort(model.holdout_mse)[:5].tolist()) == elites
    assert model.holdout_mse[untrained].min() > model.holdout_mse[sorted(elites)].max()
    assert metrics["model_train_rows"] == 800 and 1 <= metrics["model_epochs"] <= 12  # 20% held out
    # select_elites on its own: the lowest-error members, whatever their order
    assert model.select_elites(torch.tensor([5.0, 0.1, 3.0, 0.2, 9.0, 0.3, 0.4])).tolist() == [1, 3, 5, 6, 2]


def test_fit_stops_early_when_no_member_improves():
    torch.manual_seed(0)
    model = GaussianEnsemble(3, 1, members=3, elites=2, hidden=16)
    learner = EnsembleLearner(model, lr=1e-3, patience=5, max_epochs=200)  # the cap only keeps a broken stop from hanging
    obs, action, reward, next_obs = toy_data(200)
    noise = torch.randn_like(next_obs)  # targets of pure noise: held-out MSE stops improving by 1% quickly
    metrics = learner.fit(obs, action, torch.randn_like(reward), obs + noise)
    assert 7 <= metrics["model_epochs"] < 100  # epoch 1 improves on nothing; then 6 epochs (> patience) without a 1% gain


def test_log_variance_stays_within_its_learned_bounds():
    torch.manual_seed(0)
    model = GaussianEnsemble(3, 1, members=4, elites=2, hidden=16)
    with torch.no_grad():
        model.max_log_var.fill_(0.3)
        model.min_log_var.fill_(-4.0)
    x = torch.randn(64, 4) * 1e3  # extreme inputs push the raw log-variance far out
    with torch.no_grad():
        _, log_var = model(x)
    # The clamp is soft: above, it can pass max by at most softplus's excess log(1 + e^−(max − min)); below, never.
    overshoot = float(np.log1p(np.exp(-(0.3 + 4.0))))
    assert float(log_var.max()) <= 0.3 + overshoot + 1e-6 and float(log_var.min()) >= -4.0  # float32: softplus(−large) rounds to 0
    assert float(log_var.max()) > 0.25 and float(log_var.min()) < -3.5  # extreme inputs do reach both bounds
    learner = EnsembleLearner(model)
    loss, _ = learner.loss(x.expand(4, *x.shape).contiguous() * 1e-3, torch.zeros(4, 64, 4))
    loss.backward()
    assert model.max_log_var.grad is not None and model.min_log_var.grad is not None  # the bounds are learned


def test_ensemble_layers_are_one_batched_matmul_over_members():
    model = GaussianEnsemble(HOPPER_OBS, HOPPER_ACT, members=7, elites=5, hidden=200)
    assert len(model.layers()) == 5 and all(layer.weight.shape[0] == 7 for layer in model.layers())
    assert [layer.weight.shape[2] for layer in model.hidden_layers] == [200] * 4
    obs, action = torch.randn(10, HOPPER_OBS), torch.rand(10, HOPPER_ACT)
    mean, log_var = model(model.inputs(obs, action))
    assert mean.shape == log_var.shape == (7, 10, HOPPER_OBS + 1)
    next_obs, reward = model.step(obs, action)  # the elites' mean
    elite_mean = mean[model.elite_idx].mean(0)
    assert torch.allclose(next_obs, obs + elite_mean[:, :HOPPER_OBS], atol=1e-5) and torch.allclose(reward, elite_mean[:, -1], atol=1e-5)
    sampled, _ = model.sample(obs, action)
    assert sampled.shape == (10, HOPPER_OBS) and not torch.allclose(sampled, next_obs)


@pytest.mark.parametrize("task, epoch, length", [
    ("Hopper-v5", 0, 1), ("Hopper-v5", 20, 1), ("Hopper-v5", 60, 8), ("Hopper-v5", 100, 15), ("Hopper-v5", 500, 15),
    ("Ant-v5", 60, 13), ("Ant-v5", 100, 25), ("HalfCheetah-v5", 120, 1), ("Walker2d-v5", 300, 1), ("Pendulum-v1", 99, 1),
])
def test_rollout_length_schedule(task, epoch, length):
    assert rollout_length(epoch, rollout_schedule(AlgoConfig(algo="mbpo"), task)) == length


def test_configured_schedule_and_model_buffer_size():
    config = AlgoConfig(algo="mbpo", rollout_schedule=(5, 10, 2, 7))
    assert rollout_schedule(config, "Hopper-v5") == (5, 10, 2, 7)
    assert [rollout_length(e, config.rollout_schedule) for e in (0, 5, 8, 10, 11)] == [2, 2, 5, 7, 7]
    # the original's Hopper at k = 15: 1 epoch of 4 rollouts of 100K rows, 15 steps each
    assert model_buffer_capacity(AlgoConfig(algo="mbpo"), 15) == 6_000_000
    assert ROLLOUT_SCHEDULES["Hopper-v5"] == (20, 100, 1, 15)


def tiny_agent(algo: str = "mbpo", **changes) -> MBPOAgent:
    config = AlgoConfig(algo=algo, batch_size=200, hidden_sizes=(32, 32), ensemble_hidden=32, rollout_batch_size=50,
                        model_train_every=100, model_max_epochs=3, **changes)
    agent = build(config, HOPPER_OBS, HOPPER_ACT, "Hopper-v5")
    assert isinstance(agent, MBPOAgent)
    return agent


def rows(n: int, reward: float, healthy: bool = True) -> dict:
    obs = np.zeros((n, HOPPER_OBS), np.float32)
    obs[:, 0] = 1.25 if healthy else 0.5  # Hopper's z: healthy above 0.7
    return {"obs": obs, "action": np.zeros((n, HOPPER_ACT), np.float32), "reward": np.full(n, reward, np.float32),
            "next_obs": obs.copy(), "terminated": np.zeros(n, np.float32)}


def test_policy_batches_mix_real_and_model_rows_at_real_ratio():
    torch.manual_seed(0)
    agent = tiny_agent(real_ratio=0.05)
    model = rows(500, reward=-1.0)
    agent.model_learner.model_buffer.add(**{k: torch.as_tensor(v) for k, v in model.items()})
    real = Batch.from_mapping(rows(200, reward=1.0)).to("cpu")
    mixed = mixed_batch(real, agent.model_learner.sample(190), agent.real_rows)
    assert len(mixed) == 200
    assert int((mixed.reward == 1.0).sum()) == 10 and int((mixed.reward == -1.0).sum()) == 190  # int(200 · 0.05) real
    seen = []
    agent.policy_learner.update = lambda batch: seen.append(batch) or {}
    agent.update(real)
    assert int((seen[0].reward == 1.0).sum()) == 10
    all_real = tiny_agent(real_ratio=1.0)
    all_real.model_learner.model_buffer.add(**{k: torch.as_tensor(v) for k, v in model.items()})
    all_real.policy_learner.update = lambda batch: seen.append(batch) or {}
    all_real.update(real)
    assert len(seen[-1]) == 200 and bool((seen[-1].reward == 1.0).all())
    assert mixed_batch(real, None, 10) is real  # nothing imagined yet: the real batch as it is


def test_imagined_rollouts_stop_at_terminated_rows():
    torch.manual_seed(0)
    model = tiny_agent().model_learner
    hopper_terminated = task_spec("Hopper-v5").termination_fn

    def falls_if_marked(obs, action):  # a stand-in model: rows marked in feature 5 fall (z = 0.3), the rest stay healthy
        next_obs = obs.clone()
        next_obs[:, 0] = torch.where(obs[:, 5] > 0, 0.3, 1.25)
        return next_obs, torch.ones(obs.shape[0])

    model.ensemble.sample = falls_if_marked
    start = torch.zeros(10, HOPPER_OBS)
    start[:, 0] = 1.25
    start[:4, 5] = 1.0  # 4 of 10 rows fall at the first imagined step
    stored, metrics = model.rollout(start, length=5)
    assert metrics == {"rollout_transitions": 10 + 4 * 6, "rollout_terminated": 4}
    assert len(stored["reward"]) == 34 and int(stored["terminated"].sum()) == 4
    assert bool((stored["terminated"].bool() == hopper_terminated(stored["next_obs"])).all())  # d₁ from the known fn
    assert not bool(hopper_terminated(stored["obs"]).any())  # no rollout continues from a terminal state


def test_imagined_transitions_never_enter_the_real_replay():
    torch.manual_seed(0)
    agent = tiny_agent()
    replay = ReplayBuffer(1000, transition_fields(HOPPER_OBS, HOPPER_ACT))
    rng = np.random.default_rng(0)
    fake = {k: v + rng.normal(0, 0.01, v.shape).astype(np.float32) for k, v in rows(300, reward=0.5).items()}
    fake["terminated"] = np.zeros(300, np.float32)
    replay.add(Chunk(fake, lanes=1))
    before = {k: v.copy() for k, v in replay.contents().items()}
    metrics = agent.after_collect(replay, env_step=300)
    assert metrics["rollout_transitions"] > 0 and len(agent.model_learner.model_buffer) == int(metrics["rollout_transitions"])
    assert len(replay) == 300 and replay.inserted == 300
    assert all(np.array_equal(replay.contents()[k], before[k]) for k in before)
    assert agent.after_collect(replay, env_step=350) == {}  # the next fit is due 100 env steps later
    assert agent.after_collect(replay, env_step=400)["rollout_transitions"] > 0 and len(replay) == 300


@pytest.mark.parametrize("changes, message", [
    ({"elites": 8}, "elites=8 must be <= ensemble_size=7"),
    ({"rollout_schedule": [20, 10, 1, 15]}, "rollout_schedule=[20, 10, 1, 15] must be [min_epoch, max_epoch, min_length, max_length]"),
    ({"real_ratio": 1.5}, "real_ratio must be in [0, 1], got 1.5"),
    ({"model_hidden": 64}, "model_hidden=64 would be ignored"),
    ({"algo": "mbpo-as", "critic_input": "latent"}, "critic_input='latent' needs a dynamics encoder's latent"),
    ({"algo": "mbpo", "critic_input": "afterstate"}, "critic_input='afterstate' would be ignored"),
    ({"algo": "sac", "real_ratio": 0.1}, "real_ratio=0.1 would be ignored: it applies to mbpo and mbpo-as only"),
    ({"env": "afterstate_rl/PaintGym-v0"}, "needs a state-vector task"),
])
def test_bad_mbpo_settings_are_refused(changes, message):
    with pytest.raises(ConfigError, match=None) as info:
        RunConfig.from_flat({"algo": "mbpo", "env": "Hopper-v5", **changes})
    assert message in str(info.value)


def test_mbpo_as_imagines_with_the_elite_mean():
    agent = tiny_agent("mbpo-as")
    assert agent.policy_learner.model is agent.model_learner.ensemble and agent.policy_learner.needs == ("model",)
    assert tiny_agent("mbpo").policy_learner.model is None and tiny_agent("mbpo").policy_learner.needs == ()


def train(algo: str, run, tiny, steps: int) -> int:
    return main(["train", "--algo", algo, "--env", "Hopper-v5", "--steps", str(steps), "--run-dir", str(run),
                 *sets(applicable({**tiny, "algo": algo, **TINY_MBPO}))])


@pytest.mark.parametrize("algo", ["mbpo", "mbpo-as"])
def test_tiny_run_writes_metrics_and_checkpoints_and_resumes_exactly(algo, tiny, tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert train(algo, straight, tiny, 400) == 0
    assert train(algo, split, tiny, 300) == 0
    table = pq.read_table(split / "metrics.parquet").to_pylist()
    assert table[-1]["env_step"] == 300 and table[-1]["updates"] == 200 and table[-1]["critic_loss"] is not None
    fitted = [r for r in table if r.get("model_holdout_mse") is not None]
    # fits at env steps 102 (the first past the 100 warm-up steps of 2 envs; epoch 0, k = 1) and 202 (epoch 1, k = 2)
    assert [r["rollout_length"] for r in fitted] == [1.0, 2.0] and all(r["rollout_transitions"] > 0 for r in fitted)
    assert [p.name for p in list_checkpoints(split)] == ["step_000000000200", "step_000000000300"]
    assert main(["train", "--resume", str(split), "--steps", "400"]) == 0
    meta = {"algo": algo, "env": "Hopper-v5", "obs_dim": HOPPER_OBS, "act_dim": HOPPER_ACT}
    a, b = latest_checkpoint(straight, meta, None), latest_checkpoint(split, meta, None)
    assert a.runtime["env_step"] == b.runtime["env_step"] == 400
    for part in ("actor", "critic", "ensemble", "model_buffer"):  # same data, same updates, same imagined rows
        flat_a, flat_b = _tensors(a.agent[part]), _tensors(b.agent[part])
        assert flat_a.keys() == flat_b.keys() and all(torch.equal(flat_a[k], flat_b[k]) for k in flat_a), part
    assert main(["eval", str(split), "--episodes", "1"]) == 0


def _tensors(state, prefix: str = "") -> dict:
    if isinstance(state, torch.Tensor):
        return {prefix: state}
    if isinstance(state, dict):
        return {k: v for key, value in state.items() for k, v in _tensors(value, f"{prefix}.{key}").items()}
    return {}


@pytest.mark.parametrize("preset, updates", [("configs/mbpo-hopper.yaml", 20.0), ("configs/mbpo-hopper-cpu.yaml", 2.0)])
def test_presets_hold_the_original_settings_or_say_they_cut_them(preset, updates):
    from pathlib import Path

    from afterstate_rl.run.config import read_yaml_config

    path = Path(__file__).resolve().parents[2] / preset
    config = RunConfig.from_flat(read_yaml_config(path))
    algo = config.algo
    assert (algo.algo, algo.ensemble_size, algo.elites, algo.ensemble_hidden, algo.real_ratio) == ("mbpo", 7, 5, 200, 0.05)
    assert tuple(algo.rollout_schedule) == ROLLOUT_SCHEDULES["Hopper-v5"] and config.task.num_envs == 1
    assert config.runtime.updates_per_step == updates
    text = path.read_text()
    assert ("GPU" in text) if updates == 20.0 else ("CPU CUT" in text and "Cut (labelled)" in text)
    assert RunConfig.from_flat({**read_yaml_config(path), "algo": "mbpo-as", "reward_in_actor": False}).algo.afterstate


def test_report_labels_and_sweep_variants():
    from afterstate_rl.learners.algorithms import variant_table

    from afterstate_rl.report import algo_family, variant_label

    VARIANTS = variant_table()

    assert variant_label({"algo": "mbpo"}) == "MBPO"
    assert variant_label({"algo": "mbpo-as", "reward_in_actor": False}) == "MBPO-AS"
    assert variant_label({"algo": "mbpo-as", "reward_in_actor": True}) == "MBPO-AS-AR"
    assert algo_family("mbpo-as") == algo_family("mbpo") == "mbpo" and algo_family("as-sac") == "sac"
    assert VARIANTS["mbpo-as"] == {"algo": "mbpo-as", "reward_in_actor": False} and VARIANTS["mbpo"] == {"algo": "mbpo"}


def test_epochs_count_from_the_first_fit_and_the_buffer_keeps_the_newest_rows():
    torch.manual_seed(0)
    agent = tiny_agent(epoch_length=100, rollout_schedule=(1, 3, 1, 5), model_retain_epochs=2)
    model = agent.model_learner
    replay = ReplayBuffer(1000, transition_fields(HOPPER_OBS, HOPPER_ACT))
    replay.add(Chunk(rows(300, reward=0.5), lanes=1))
    agent.after_collect(replay, env_step=5000)  # the first fit, after a 5000-step warm-up: epoch 0
    assert model.epoch(5000) == 0 and model.epoch(5099) == 0 and model.epoch(5250) == 2 and model.length == 1
    # capacity = retain 2 epochs x k x 50 start states x (100 / 100) fits per epoch
    assert model.model_buffer.capacity == model_buffer_capacity(agent.config, 1) == 100
    agent.after_collect(replay, env_step=5200)
    assert model.length == 3 and model.model_buffer.capacity == 300
    buffer = model.model_buffer
    buffer.resize(10)
    marks = torch.arange(25, dtype=torch.float32)
    buffer.add(torch.zeros(25, HOPPER_OBS), torch.zeros(25, HOPPER_ACT), marks, torch.zeros(25, HOPPER_OBS), torch.zeros(25))
    assert buffer.rows()["reward"].tolist() == list(range(15, 25))  # a ring: the newest 10
    buffer.resize(4)
    assert buffer.rows()["reward"].tolist() == [21.0, 22.0, 23.0, 24.0]


RAY_TINY = {"runtime": "ray", "num_workers": 2, "chunk_size": 32, "sample_batches": 2, "publish_every": 20}


@pytest.mark.parametrize("algo", ["mbpo-as", pytest.param("mbpo", marks=pytest.mark.slow)])
def test_mbpo_through_the_ray_runtime_fits_beside_the_policy_learner_and_resumes(algo, tiny, ray_local, tmp_path, capfd):
    from afterstate_rl.distributed.actor_table import actor_requests

    flat = applicable({**tiny, **TINY_MBPO, **RAY_TINY, "algo": algo})
    assert "model learner" in actor_requests(RunConfig.from_flat(flat))  # MBPO's fits and rollouts: an actor of their own
    run = tmp_path / "run"
    assert main(["train", "--algo", algo, "--env", "Hopper-v5", "--steps", "500", "--run-dir", str(run), *sets(flat)]) == 0
    # Actors find their peers by name: no handle is a constructor argument that Ray warns a restart could lose.
    assert "constructor arguments in the object store" not in capfd.readouterr().err
    rows = pq.read_table(run / "metrics.parquet").to_pylist()
    last = rows[-1]
    assert last["env_step"] >= 500 and last["policy_updates"] > 0 and last["critic_loss"] is not None
    assert last["model_fits"] >= 2 and last["model_updates"] > 0 and last["rollout_length"] >= 1
    assert all(r["model_fits"] >= 1 for r in rows if r["policy_updates"])  # no SAC update before the first rollout
    # Only the policy learner samples the replay under the limiter (a model-learner consumer that
    # never samples would have stalled the env workers): about batch_size transitions per env step.
    assert last["policy_samples_per_insert"] == pytest.approx(tiny["batch_size"], rel=0.5)
    assert last.get("model_samples_per_insert") is None and last["model_fit_lag_env_steps"] >= 0
    ckpt = latest_checkpoint(run, {"algo": algo, "env": "Hopper-v5", "obs_dim": HOPPER_OBS, "act_dim": HOPPER_ACT}, None)
    held = ckpt.runtime["env_step"]
    replay = ReplayBuffer.load(ckpt.path / "replay.arrow")
    assert len(replay) == replay.inserted == held  # imagined rows stay in the model buffer, never in the real replay
    assert len(ckpt.agent["model_buffer"]["rows"]["reward"]) > 0 and ckpt.agent["counters"]["model_updates"] > 0
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    assert main(["train", "--resume", str(run), "--steps", "700"]) == 0
    resumed = pq.read_table(run / "metrics.parquet").to_pylist()
    after = [r for r in resumed if r["env_step"] > held]
    assert after and after[-1]["env_step"] >= 700
    assert min(r["model_fits"] for r in after) >= ckpt.agent["ensemble_counters"]["fits"]  # the fits went on from the checkpoint's


def test_the_ray_learners_take_their_parts_of_an_mbpo_checkpoint():
    from afterstate_rl.learners import make_policy, make_policy_learner
    from afterstate_rl.learners.agent_state import merge_states, split_state
    from afterstate_rl.learners.mbpo import MBPOModelLearner

    torch.manual_seed(0)
    agent = tiny_agent("mbpo-as")
    replay = ReplayBuffer(1000, transition_fields(HOPPER_OBS, HOPPER_ACT))
    replay.add(Chunk(rows(300, reward=0.5), lanes=1))
    agent.after_collect(replay, env_step=300)
    agent.update(Batch.from_mapping(rows(200, reward=1.0)))
    state = agent.state_dict()
    policy_part, model_part = split_state(state)
    assert set(model_part) == {"ensemble", "ensemble_opt", "ensemble_counters", "model_buffer", "mbpo", "counters"}
    assert merge_states(policy_part, model_part).keys() == state.keys()
    # Each built on its own, as in its Ray actor: the model learner with an acting copy of the actor.
    task = task_spec("Hopper-v5")
    model = MBPOModelLearner(agent.config, HOPPER_OBS, HOPPER_ACT, task, make_policy(agent.config, HOPPER_OBS, HOPPER_ACT, task).actor)
    model.load_state_dict(model_part)
    policy = make_policy_learner(agent.config, HOPPER_OBS, HOPPER_ACT, task)
    policy.load_state_dict(policy_part)
    assert policy.needs == ("model",) and model.updates == agent.model_learner.updates > 0
    assert torch.equal(model.model_buffer.rows()["reward"], agent.model_learner.model_buffer.rows()["reward"])
    assert model.trained_at == 300 and model.due(400) and not model.due(399)
    # What the Ray runtime's data model actor reads of it, through the spec: the DataModel protocol.
    from afterstate_rl.learners.algorithms import DataModel, algorithm_spec

    built = algorithm_spec("mbpo-as").data_model(agent.config, HOPPER_OBS, HOPPER_ACT, task,
                                                 make_policy(agent.config, HOPPER_OBS, HOPPER_ACT, task).actor, "cpu")
    assert isinstance(built, DataModel) and isinstance(model, DataModel) and not isinstance(agent.policy_learner, DataModel)
    assert built.next_fit_at(250) == 250 and model.next_fit_at(250) == 300 + agent.config.model_train_every
    assert model.fits == agent.model_learner.fits == 1
    assert all(torch.equal(v, model_part["ensemble"][k]) for k, v in model.weights().items()) and model.weights().keys() == model_part["ensemble"].keys()
