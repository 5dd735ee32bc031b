"""The local runtime: replay hygiene, determinism, checkpoint/resume, and failure handling."""

import hashlib
import shutil

import gymnasium as gym
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from afterstate_rl.run import CheckpointError, LocalRuntime, NonFiniteEnvError, RunConfig
from conftest import applicable, as_sets
from afterstate_rl.envs import kinds as kinds_module
from afterstate_rl.run.checkpoint import list_checkpoints, load_checkpoint
from afterstate_rl.envs.pendulum_gt import pendulum_dynamics


def config(tiny, **changes) -> RunConfig:
    return RunConfig.from_flat(applicable({**tiny, "total_steps": 300, **changes}))


def folder_digest(path) -> dict:
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.rglob("*")) if p.is_file()}


def test_replay_never_holds_autoreset_steps(tiny, tmp_path):
    """With 7-step episodes, every stored (s, a, s₁) must satisfy Pendulum's exact dynamics."""
    rt = LocalRuntime(config(tiny, max_episode_steps=7, num_envs=3, total_steps=210, algo="sac"), tmp_path / "r")
    rt.run()
    n = len(rt.replay)
    data = {k: torch.from_numpy(v[:n]).double() for k, v in rt.replay._data.items()}
    predicted = pendulum_dynamics(data["obs"], data["action"])
    assert n == 210
    assert torch.allclose(predicted, data["next_obs"], atol=1e-4)
    assert data["terminated"].sum() == 0  # truncations are not terminations


def test_same_seed_same_run(tiny, tmp_path):
    weights = []
    for name in ("a", "b"):
        rt = LocalRuntime(config(tiny, algo="as-sac"), tmp_path / name)
        rt.run()
        weights.append([p.detach().clone() for p in rt.agent.policy.actor.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*weights))
    ra = pq.read_table(tmp_path / "a" / "metrics.parquet").column("critic_loss").to_pylist()
    rb = pq.read_table(tmp_path / "b" / "metrics.parquet").column("critic_loss").to_pylist()
    assert ra == rb


def test_resume_restores_buffer_step_weights_and_appends_metrics(tiny, tmp_path):
    run = tmp_path / "r"
    first = LocalRuntime(config(tiny, algo="as-td3", total_steps=200), run)
    first.run()
    ckpt = load_checkpoint(list_checkpoints(run)[-1], {})
    resumed = LocalRuntime(config(tiny, algo="as-td3", total_steps=400), run, resume=True)
    assert resumed.env_step == 200 == ckpt.runtime["env_step"]
    assert resumed.replay.same_contents(first.replay)
    modules = {**resumed.agent.policy_learner.modules(), "model": resumed.agent.model_learner.model}
    for name, module in modules.items():
        for key, value in module.state_dict().items():
            assert torch.equal(value, ckpt.agent[name][key]), f"{name}.{key}"
    assert resumed.agent.policy_learner.critic_opt.state_dict()["state"][0]["step"] == first.agent.policy_learner.critic_opt.state_dict()["state"][0]["step"]
    assert np.array_equal(resumed.rng.integers(0, 1 << 30, 5), first.rng.integers(0, 1 << 30, 5))
    resumed.run()
    steps = pq.read_table(run / "metrics.parquet").column("env_step").to_pylist()
    assert steps == sorted(steps) and steps[-1] == 400 and 200 in steps  # appended, not restarted
    assert resumed.replay.inserted == 400


def test_resume_via_cli_continues(tiny, tmp_path):
    from afterstate_rl.cli import main

    run = tmp_path / "r"
    flat = as_sets(applicable({**tiny, "algo": "sac"}))
    assert main(["train", "--algo", "sac", "--steps", "200", "--run-dir", str(run), *flat]) == 0
    assert main(["train", "--resume", str(run), "--steps", "300"]) == 0
    assert pq.read_table(run / "metrics.parquet").column("env_step").to_pylist()[-1] == 300
    assert main(["train", "--resume", str(run), "--algo", "td3"]) == 2


def test_truncated_checkpoint_is_reported_and_folder_untouched(tiny, tmp_path):
    run = tmp_path / "r"
    LocalRuntime(config(tiny, total_steps=200), run).run()
    state = list_checkpoints(run)[-1] / "state.pt"
    state.write_bytes(state.read_bytes()[: len(state.read_bytes()) // 2])
    before = folder_digest(run)
    with pytest.raises(CheckpointError, match="corrupt"):
        LocalRuntime(config(tiny, total_steps=400), run, resume=True)
    assert folder_digest(run) == before


def test_truncated_replay_snapshot_is_reported(tiny, tmp_path):
    run = tmp_path / "r"
    LocalRuntime(config(tiny, total_steps=200), run).run()
    replay = list_checkpoints(run)[-1] / "replay.arrow"
    replay.write_bytes(replay.read_bytes()[:500])
    before = folder_digest(run)
    with pytest.raises(CheckpointError, match="replay.arrow"):
        LocalRuntime(config(tiny, total_steps=400), run, resume=True)
    assert folder_digest(run) == before


def test_checkpoint_of_another_algo_is_refused(tiny, tmp_path):
    LocalRuntime(config(tiny, algo="sac", total_steps=200), tmp_path / "sac").run()
    LocalRuntime(config(tiny, algo="td3", total_steps=200), tmp_path / "td3").run()
    shutil.rmtree(tmp_path / "td3" / "checkpoints")
    shutil.copytree(tmp_path / "sac" / "checkpoints", tmp_path / "td3" / "checkpoints")
    before = folder_digest(tmp_path / "td3")
    with pytest.raises(CheckpointError, match="algo='sac'.*algo='td3'"):
        LocalRuntime(config(tiny, algo="td3", total_steps=400), tmp_path / "td3", resume=True)
    assert folder_digest(tmp_path / "td3") == before


class NaNAfter(gym.vector.VectorWrapper):
    """Emits NaN in env 1's observation from vector step `k` on."""

    def __init__(self, env, k):
        super().__init__(env)
        self.k, self.t = k, 0

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        self.t += 1
        if self.t >= self.k:
            obs = obs.copy()
            obs[1, 0] = np.nan
        return obs, reward, terminated, truncated, info


def test_non_finite_observation_stops_with_step_env_and_checkpoint(tiny, tmp_path, monkeypatch):
    real = kinds_module.make_vector
    monkeypatch.setattr(kinds_module, "make_vector", lambda *a, **k: NaNAfter(real(*a, **k), 60))
    rt = LocalRuntime(config(tiny, total_steps=400), tmp_path / "r")
    with pytest.raises(NonFiniteEnvError, match="env 1 emitted a non-finite observation at its env step 118"):
        rt.run()
    ckpt = load_checkpoint(list_checkpoints(tmp_path / "r")[-1], {})
    assert ckpt.runtime["env_step"] == 118 and len(ckpt.replay) == 118
