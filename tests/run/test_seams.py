"""The seams of README's Architecture section: task kinds, one replay interface, typed batches, learner objects, the
schedule, and run folders written before them."""

import json
import re
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from afterstate_rl.cli import main
from afterstate_rl.replay import load_replay, make_replay
from afterstate_rl.run import Schedule
from afterstate_rl.replay.buffer import ReplayError
from afterstate_rl.envs import (
    TASKS,
    Chunk,
    NonFiniteTransitionError,
    PaintConfig,
    TaskConfig,
    TaskSpec,
    UnknownTaskKindError,
    VectorStorage,
    task_kind,
)
from afterstate_rl.envs.termination import never_terminates
from afterstate_rl.learners import AlgoConfig, Batch, build, make_model_learner, make_policy_learner
from afterstate_rl.learners.agent_state import merge_states, split_state

ROOT = Path(__file__).resolve().parents[2]
LEGACY = Path(__file__).resolve().parents[1] / "data" / "legacy-as-sac-pendulum"


def test_schedule_ticks_at_intervals_and_at_the_end():
    schedule = Schedule(total_steps=250, eval_interval=100, log_interval=40, checkpoint_interval=200)
    seen = {step: schedule.tick(step) for step in range(16, 257, 16)}  # 16 env steps per vector step
    assert [s for s, d in seen.items() if d.evaluate] == [112, 208, 256]  # 100 and 200 are crossed mid-step; the end
    assert [s for s, d in seen.items() if d.checkpoint] == [208, 256]
    assert all(d.log for d in seen.values() if d.evaluate)  # an evaluation is always logged
    assert [s for s, d in seen.items() if d.finished] == [256]
    restored = Schedule(250, 100, 40, 200)
    restored.load_state_dict(schedule.state_dict())
    assert restored.state_dict() == schedule.state_dict() == {"next_eval": 300, "next_log": 280, "next_checkpoint": 400}


def test_unknown_task_kind_is_refused_naming_the_known_ones(monkeypatch):
    monkeypatch.setitem(TASKS, "Pendulum-v1", TaskSpec("Pendulum-v1", never_terminates, kind="candidate-set"))
    with pytest.raises(UnknownTaskKindError, match="kind 'candidate-set'; known kinds: vector, canvas"):
        task_kind(TaskConfig(env="Pendulum-v1"))


def test_vector_collector_chunks_are_time_major_and_count_returns():
    kind = task_kind(TaskConfig(env="Pendulum-v1", max_episode_steps=5))
    collector = kind.collector(kind.make_vector(3, 0), seed=0, source=7)
    chunk = collector.collect(None, steps=10)
    assert chunk.lanes == 3 and chunk.source == 7 and len(chunk) == 30
    assert set(chunk.rows) == set(kind.storage(3).fields)
    # Row k is lane k % 3 of vector step k // 3: each lane's s₁ is its next row's s, except at episode ends.
    obs, next_obs = chunk.rows["obs"].reshape(10, 3, -1), chunk.rows["next_obs"].reshape(10, 3, -1)
    continues = np.all(np.isclose(next_obs[:-1], obs[1:]), axis=-1)
    assert continues[[0, 1, 2, 3, 5, 6, 7, 8]].all() and not continues[[4]].any()  # 5-step episodes reset after step 4
    assert len(collector.pop_returns()) == 6 and collector.pop_returns() == []  # two episodes per lane, drained once


def test_canvas_collector_keeps_the_last_canvas_of_an_episode():
    kind = task_kind(TaskConfig(env="afterstate_rl/PaintGym-v0", paint=PaintConfig(canvas_size=16, dataset_limit=8), max_episode_steps=3))
    collector = kind.collector(kind.make_vector(2, 0), seed=0)
    rows = collector.collect(None, steps=6).rows
    last = rows["step"] == 2
    assert last.sum() == 4 and rows["next_canvas"][last].max() > 0  # the painted final canvas, not the reset one
    assert (rows["canvas"][rows["step"] == 0] == 0).all()  # episodes start from the black canvas
    assert set(rows) == {"canvas", "next_canvas", "target_index", "step", "action", "reward", "terminated"}
    batch = make_replay(kind.storage(2), 100)
    batch.add(Chunk(rows, 2))
    sample = batch.sample(5, np.random.default_rng(0))
    assert isinstance(sample, Batch) and sample.obs.shape == (5, 16, 16, 3) and sample.obs.dtype == np.uint8  # compact over Ray
    planes = sample.to("cpu")
    assert planes.obs.shape == (5, *kind.obs_shape) == planes.next_obs.shape and planes.extras == {} and planes.decode is None
    assert torch.equal(planes.obs[:, :3], torch.from_numpy(sample.obs).permute(0, 3, 1, 2) / 255.0)
    assert torch.allclose(planes.next_obs[:, 6] - planes.obs[:, 6], torch.full((5, 16, 16), 1 / 3))  # the step plane advances


class NaNReward(gym.vector.VectorWrapper):
    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        reward = reward.copy()
        reward[1] = np.nan
        return obs, reward, terminated, truncated, info


def test_a_non_finite_reward_is_named_and_never_returned():
    kind = task_kind(TaskConfig(env="Pendulum-v1"))
    collector = kind.collector(NaNReward(kind.make_vector(2, 0)), seed=0, source=3)
    with pytest.raises(NonFiniteTransitionError, match="source 3 env 1 emitted a non-finite reward at its env step 0"):
        collector.collect(None, steps=4)


def test_replays_share_one_interface_and_check_their_spec(tmp_path):
    kind = task_kind(TaskConfig(env="Pendulum-v1"))
    replay = make_replay(kind.storage(2), 50)
    replay.add(kind.collector(kind.make_vector(2, 0), seed=0).collect(None, 8))
    replay.save(tmp_path / "r.arrow")
    assert load_replay(tmp_path / "r.arrow", kind.storage(2)).same_contents(replay)
    other = task_kind(TaskConfig(env="Hopper-v5")).storage(2)
    with pytest.raises(ReplayError, match="this task stores"):
        load_replay(tmp_path / "r.arrow", other)
    with pytest.raises(ReplayError, match="no replay stores dict"):
        make_replay({"obs": 3}, 10)
    assert isinstance(kind.storage(2), VectorStorage)


def test_batches_from_ray_are_read_only_and_still_train():
    readonly = np.zeros((4, 3), np.float32)
    readonly.flags.writeable = False
    batch = Batch(readonly, np.zeros((4, 1), np.float32), np.zeros(4, np.float32), readonly, np.zeros(4, np.float32)).to("cpu")
    batch.obs.add_(1.0)  # a copy, not a view of the read-only array
    assert readonly.sum() == 0 and batch.obs.sum() == 12


def test_learners_split_and_merge_into_the_checkpoint_layout():
    config = AlgoConfig(algo="as-td3", hidden_sizes=(8,), model_hidden=8, target_noise=0.0)
    agent = build(config, 3, 1, "Pendulum-v1")
    batch = Batch(*(torch.randn(16, *s) for s in ((3,), (1,), (), (3,), ())))
    agent.update(batch)
    agent.update(batch)
    state = agent.state_dict()
    assert state["counters"] == {"policy_updates": 2, "model_updates": 2}
    assert {"actor", "actor_target", "critic", "critic_target", "model", "model_opt", "log_alpha"} <= set(state)
    policy_part, model_part = split_state(state)
    assert merge_states(policy_part, model_part).keys() == state.keys()
    # The Ray learners, each built on its own, take their parts of the same state.
    model_learner = make_model_learner(config, 3, 1, TASKS["Pendulum-v1"])
    policy_learner = make_policy_learner(config, 3, 1, TASKS["Pendulum-v1"])
    model_learner.load_state_dict(model_part)
    policy_learner.load_state_dict(policy_part)
    policy_learner.load_model(model_learner.weights())
    assert policy_learner.model is not model_learner.model and model_learner.updates == policy_learner.updates == 2
    assert torch.allclose(policy_learner.td_target(batch), agent.policy_learner.td_target(batch))
    assert make_model_learner(AlgoConfig(algo="sac"), 3, 1, TASKS["Pendulum-v1"]) is None
    assert make_policy_learner(AlgoConfig(algo="as-sac", models="ground-truth"), 3, 1, TASKS["Pendulum-v1"]).needs == ()


def test_runtime_code_never_asks_which_task_it_runs():
    for name in ("afterstate_rl/run/local.py", "distributed/ray_runtime.py", "distributed/actor_common.py", "distributed/actor_table.py",
                 "distributed/env_worker.py", "distributed/learner_actors.py", "distributed/replay_actor.py",
                 "distributed/weight_store.py", "afterstate_rl/run/schedule.py", "afterstate_rl/run/folder.py", "afterstate_rl/run/loop.py"):
        text = (ROOT / name).read_text()
        found = re.findall(r"paint(?!gym-v0)|canvas|is_paint|Pendulum", text, flags=re.IGNORECASE)
        assert not found, f"{name} mentions {sorted(set(found))}"


def test_a_run_folder_written_before_the_task_seam_evaluates_and_resumes(tmp_path):
    """tests/data/legacy-as-sac-pendulum was written by the code before this redraw (AS-SAC, 200 steps)."""
    run = tmp_path / "legacy"
    shutil.copytree(LEGACY, run)
    before = json.loads((run / "eval" / "step_000000000200.json").read_text())
    assert main(["eval", str(run), "--episodes", "2", "--seed", "1000000"]) == 0
    again = json.loads((run / "eval" / "checkpoint_step_000000000200.json").read_text())
    assert again["returns"] == pytest.approx(before["returns"], abs=1e-3)  # the same policy, the same episodes
    assert main(["train", "--resume", str(run), "--steps", "300"]) == 0
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step_000000000300"]


def test_config_yaml_holds_the_sections_a_run_reads_and_old_keys_read_as_they_ran(tmp_path):
    from afterstate_rl.run.config import RunConfig
    from afterstate_rl.run.folder import read_run_config, write_run_config

    local = RunConfig.from_flat({"env": "Pendulum-v1", "batch_size": 64})
    write_run_config(tmp_path, local)
    assert list(yaml.safe_load((tmp_path / "config.yaml").read_text())) == ["task", "algo", "runtime"]
    assert read_run_config(tmp_path) == local
    paint = RunConfig.from_flat({"env": "afterstate_rl/PaintGym-v0", "algo": "as-ddpg", "canvas_size": 32, "runtime": "ray", "num_workers": 3})
    write_run_config(tmp_path, paint)
    doc = yaml.safe_load((tmp_path / "config.yaml").read_text())
    assert list(doc) == ["task", "paint", "algo", "runtime", "ray"] and doc["paint"]["canvas_size"] == 32
    assert read_run_config(tmp_path) == paint
    # a Ray run folder written while the limiter's ratio was a key of its own: 0 was the limiter off,
    # a number that many sampled transitions per inserted one (updates_per_step × batch_size now)
    for stored, expected in ((0, {"rate_limiter": False}), (128, {"updates_per_step": 2.0}), (None, {})):
        doc = {"task": {"env": "Pendulum-v1"}, "algo": {"batch_size": 64},
               "runtime": {"runtime": "ray", "samples_per_insert": stored, "limiter_tolerance": 10_000}}
        (tmp_path / "config.yaml").write_text(yaml.safe_dump(doc))
        config = read_run_config(tmp_path)
        assert config == RunConfig.from_flat({"env": "Pendulum-v1", "batch_size": 64, "runtime": "ray", "limiter_tolerance": 10_000,
                                              **expected})
