"""Any Gymnasium env with a flat Box observation and a bounded Box action, by id or as
`package.module:Id-v0`: the general path beside this project's own tasks."""

import gymnasium as gym
import numpy as np
import pyarrow.parquet as pq
import pytest
from afterstate_rl.run.config import ConfigError, RunConfig
from afterstate_rl.envs import task_spec
from conftest import as_sets

import afterstate_rl
from afterstate_rl.cli import main
from afterstate_rl.sweep import Grid, plan_sweep

LOW, HIGH = np.array([0.0, -5.0], np.float32), np.array([2.0, 1.0], np.float32)
QUICK = {"num_envs": 2, "warmup_steps": 40, "batch_size": 16, "hidden_sizes": [16, 16], "eval_episodes": 2, "eval_interval": 80,
         "log_interval": 40, "checkpoint_interval": 80, "buffer_size": 500, "progress": False}


class AsymmetricReach(gym.Env):
    """Reach a point of an action box that is not [-1, 1] and not symmetric: reward −‖a − a*‖²,
    a* = (1.5, 0.5) in the env's own units; an action outside the box is an error."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(LOW, HIGH, dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), {}

    def step(self, action):
        action = np.asarray(action)
        if not (np.all(action >= LOW - 1e-5) and np.all(action <= HIGH + 1e-5)):
            raise ValueError(f"action {action} outside {LOW}..{HIGH}")
        reward = -float(np.sum((action - np.array([1.5, 0.5])) ** 2))
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), reward, False, False, {}


gym.register("AsymmetricReach-v0", entry_point=AsymmetricReach, max_episode_steps=20)
ENV = f"{__name__}:AsymmetricReach-v0"  # the module is imported first, by every process of the run


def test_an_env_of_ones_own_trains_with_actions_in_its_own_bounds_and_loads(tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--algo", "sac", "--env", ENV, "--steps", "80", "--run-dir", str(run), *as_sets(QUICK)]) == 0
    assert pq.read_table(run / "metrics.parquet").to_pylist()[-1]["updates"] > 0
    agent = afterstate_rl.load(run)
    env = agent.make_env(2)
    obs, _ = env.reset(seed=0)
    action = agent.predict(obs)
    assert action.shape == (2, 2) and np.all(action >= LOW - 1e-5) and np.all(action <= HIGH + 1e-5)
    # the policy's -1 and +1 reach the bounds: the rescaling is to this env's box, per dimension
    assert np.allclose(agent._bounds[0], LOW) and np.allclose(agent._bounds[1], HIGH)
    env.close()


def test_an_afterstate_agent_on_an_env_without_a_known_termination_function_learns_one():
    assert RunConfig.from_flat({"algo": "as-sac", "env": "InvertedPendulum-v5"}).algo.imagined_termination == "learned"
    assert RunConfig.from_flat({"algo": "as-sac", "env": "Hopper-v5"}).algo.imagined_termination == "known"  # the registry's
    with pytest.raises(ConfigError, match=r"imagined_termination='known' needs the env's termination function.*use learned"):
        RunConfig.from_flat({"algo": "as-sac", "env": "InvertedPendulum-v5", "imagined_termination": "known"})
    with pytest.raises(ConfigError, match=r"rolls its model out through the env's termination function"):
        RunConfig.from_flat({"algo": "mbpo", "env": "InvertedPendulum-v5"})
    assert RunConfig.from_flat({"algo": "as-sac", "env": "InvertedPendulum-v5", "imagined_termination": "value"}).task.env == "InvertedPendulum-v5"
    assert task_spec("Hopper-v5").termination_fn is not None  # the registry's own knowledge stays


def test_an_afterstate_agent_trains_on_a_registered_gymnasium_env(tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--algo", "as-sac", "--env", "InvertedPendulum-v5", "--steps", "80", "--run-dir", str(run),
                 "--set", "model_hidden=16", "--set", "eval_max_episode_steps=30", *as_sets(QUICK)]) == 0
    last = pq.read_table(run / "metrics.parquet").to_pylist()[-1]
    assert last["updates"] > 0 and last["dynamics_loss"] is not None and last["termination_loss"] is not None
    (trial,) = plan_sweep(Grid(algos=["sac"], envs={ENV: None}, seeds=[0]), tmp_path / "sweep")
    assert trial.config.task.env == ENV


@pytest.mark.parametrize("env, message", [
    ("CartPole-v1", r"has action space Discrete\(2\); continuous control needs a flat Box action"),
    ("CarRacing-v3", r"observation space|cannot be made"),
    ("InvertedPendulm-v5", r"did you mean InvertedPendulum-v5"),
    ("no_such_package:Thing-v0", r"module 'no_such_package' cannot be imported"),
])
def test_an_env_the_algorithms_cannot_use_is_refused_in_one_line(env, message, capsys):
    assert main(["train", "--algo", "sac", "--env", env, "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert __import__("re").search(message, err), err


class Unbounded(AsymmetricReach):
    action_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)


gym.register("UnboundedReach-v0", entry_point=Unbounded, max_episode_steps=20)


def test_unbounded_actions_are_refused_naming_the_space():
    with pytest.raises(ConfigError, match=r"has unbounded actions Box\(-inf, inf"):
        RunConfig.from_flat({"algo": "sac", "env": f"{__name__}:UnboundedReach-v0"})


@pytest.mark.slow  # a Ray run (about 20 s)
def test_a_registered_gymnasium_env_trains_on_the_ray_runtime(tmp_path, ray_local):
    run = tmp_path / "run"
    assert main(["train", "--algo", "td3", "--env", "InvertedPendulum-v5", "--steps", "200", "--run-dir", str(run), "--runtime", "ray",
                 "--set", "chunk_size=32", "--set", "eval_max_episode_steps=30", *as_sets(QUICK)]) == 0
    assert afterstate_rl.load(run).env_step >= 200


def test_env_kwargs_reach_gym_make_and_are_refused_where_a_task_has_keys_of_its_own(tmp_path):
    config = RunConfig.from_flat({"algo": "sac", "env": "Pendulum-v1", "env_kwargs": "{g: 2.5}"})
    assert config.task.env_kwargs == {"g": 2.5}
    from afterstate_rl.envs import task_kind

    env = task_kind(config.task).make_vector(2, 0)
    assert env.unwrapped.envs[0].unwrapped.g == 2.5
    env.close()
    with pytest.raises(ConfigError, match=r"env_kwargs=\{'canvas_size': 32\} are gym.make's keyword arguments"):
        RunConfig.from_flat({"algo": "ddpg", "env": "afterstate_rl/PaintGym-v0", "env_kwargs": {"canvas_size": 32}})
    with pytest.raises(ConfigError, match=r"env_kwargs=.* is not a mapping"):
        RunConfig.from_flat({"env_kwargs": "[1, 2]"})
    run = tmp_path / "run"
    assert main(["train", "--algo", "sac", "--env", "Pendulum-v1", "--steps", "80", "--set", "env_kwargs={g: 2.5}", "--run-dir", str(run),
                 *as_sets(QUICK)]) == 0
    assert afterstate_rl.load(run).make_env(1).unwrapped.envs[0].unwrapped.g == 2.5  # config.yaml kept them


class Drift(gym.Env):
    """A user's own env in a few lines: keep a drifting point inside [-1, 1]; leaving it ends the
    episode (a termination, which no task entry here knows)."""

    observation_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.5, 0.5, 2)
        return self.state.astype(np.float32), {}

    def step(self, action):
        x, v = self.state
        v = 0.9 * v + 0.1 * float(action[0]) + 0.05 * self.np_random.normal()
        self.state = np.array([x + v, v])
        return self.state.astype(np.float32), 1.0 - float(x * x), bool(abs(x + v) > 1.0), False, {}


gym.register("Drift-v0", entry_point=Drift, max_episode_steps=50)
DRIFT = f"{__name__}:Drift-v0"


def _train_resume_evaluate(algo: str, run, runtime: list[str]) -> None:
    extra = ["--set", "model_hidden=16"] if algo.startswith("as-") else []
    assert main(["train", "--algo", algo, "--env", DRIFT, "--steps", "80", "--run-dir", str(run), *runtime, *extra, *as_sets(QUICK)]) == 0
    target = afterstate_rl.load(run).env_step + 80  # the Ray runtime's env workers may pass 80 by a chunk
    assert main(["train", "--resume", str(run), "--steps", str(target)]) == 0
    rows = pq.read_table(run / "metrics.parquet").to_pylist()
    assert rows[-1]["env_step"] >= target and [r["env_step"] for r in rows] == sorted(r["env_step"] for r in rows)
    if algo.startswith("as-"):  # no known termination function: the world model learns one
        assert RunConfig.from_flat({"algo": algo, "env": DRIFT}).algo.imagined_termination == "learned"
        assert rows[-1]["termination_loss"] is not None
    assert main(["eval", str(run), "--episodes", "2"]) == 0
    assert afterstate_rl.load(run).env_step >= target


def test_an_env_of_ones_own_with_terminations_trains_resumes_evaluates_and_reports(tmp_path, capsys):
    for algo in ("sac", "as-sac"):
        _train_resume_evaluate(algo, tmp_path / "runs" / algo, [])
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "report")]) == 0
    table = (tmp_path / "report" / "report.md").read_text()
    assert DRIFT in table and "SAC" in table and "AS-SAC" in table


@pytest.mark.slow  # a Ray instance of its own, two Ray runs and their resumes (about a minute)
def test_an_env_of_ones_own_with_terminations_on_the_ray_runtime(tmp_path, monkeypatch):
    import os
    from pathlib import Path

    import ray
    from conftest import own_cluster

    if os.environ.get("AFTERSTATE_MUTATION"):
        pytest.skip("Ray-backed test: not run under mutation testing")
    own_cluster()
    monkeypatch.chdir(Path(__file__).parent)  # Ray's workers import the env's module from the driver's working directory
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        for algo in ("sac", "as-sac"):
            _train_resume_evaluate(algo, tmp_path / "runs" / algo, ["--runtime", "ray", "--set", "chunk_size=32"])
        assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "report")]) == 0
        assert DRIFT in (tmp_path / "report" / "report.md").read_text()
    finally:
        ray.shutdown()
