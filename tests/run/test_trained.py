"""`afterstate_rl.load(run_dir)`: a trained agent in Python, for every algorithm family and task
kind, reproducing what `afterstate eval` measures on the same checkpoint."""

import numpy as np
import pytest

import afterstate_rl
from afterstate_rl.cli import main
from afterstate_rl.run.checkpoint import CheckpointError
from afterstate_rl.run.folder import EVAL_SEED_OFFSET, evaluate_run
from afterstate_rl.envs.kinds import evaluate_vector

from conftest import applicable, as_sets

QUICK = {"num_envs": 2, "warmup_steps": 40, "batch_size": 16, "hidden_sizes": [16, 16], "model_hidden": 16, "eval_episodes": 1,
         "eval_max_episode_steps": 25, "eval_interval": 60, "log_interval": 60, "checkpoint_interval": 60, "buffer_size": 500,
         "progress": False}
MBPO = {"ensemble_size": 2, "elites": 1, "ensemble_hidden": 16, "rollout_batch_size": 20, "model_train_every": 40, "model_max_epochs": 1,
        "epoch_length": 40, "rollout_schedule": [0, 1, 1, 1]}
RECSIM = "afterstate_rl/RecSim-v0"
CASES = [("sac", "Pendulum-v1"), ("as-sac", "Pendulum-v1"), ("td3", "Hopper-v5"), ("as-ddpg", "Pendulum-v1"), ("mbpo", "Pendulum-v1"),
         ("dqn", RECSIM), ("as-dqn", RECSIM)]


def train(tmp_path, algo: str, env: str) -> tuple:
    flat = applicable({"algo": algo, **QUICK, **(MBPO if algo.startswith("mbpo") else {})})
    if env == RECSIM:
        flat = {k: v for k, v in flat.items() if k != "eval_max_episode_steps"}
    run = tmp_path / algo
    assert main(["train", "--algo", algo, "--env", env, "--steps", "60", "--run-dir", str(run), *as_sets(flat)]) == 0
    return run, flat


@pytest.mark.parametrize("algo,env", CASES)
def test_load_reproduces_afterstate_eval_through_predict_in_the_envs_own_units(algo, env, tmp_path):
    run, _ = train(tmp_path, algo, env)
    record = evaluate_run(run, episodes=3)  # what `afterstate eval RUN --episodes 3` measures and writes
    agent = afterstate_rl.load(run)
    assert agent.env_step == record["env_step"] and agent.config.algo.algo == algo
    assert agent.evaluate(3).returns.tolist() == record["returns"]
    env_ = agent.make_env(3)  # the task as Gymnasium gives it: actions in its own units
    returns = evaluate_vector(agent.predict, env_, agent.config.runtime.seed + EVAL_SEED_OFFSET)
    assert returns == pytest.approx(record["returns"], rel=1e-4, abs=1e-4)
    obs, _ = env_.reset(seed=0)
    one = agent.predict(obs[0])  # one observation, one action
    if env == RECSIM:
        assert np.issubdtype(one.dtype, np.integer) and one.shape == ()
    else:
        space = env_.single_action_space
        assert one.shape == space.shape and np.all(one >= space.low - 1e-6) and np.all(one <= space.high + 1e-6)
        if env == "Hopper-v5":  # bounds [-1, 1]: the rescaling is the identity; Pendulum's [-2, 2] doubles
            assert np.allclose(agent.predict(obs), agent._policy.act(obs.astype(np.float32), deterministic=True), atol=1e-6)
    env_.close()


def test_load_takes_a_chosen_checkpoint_and_names_the_ones_there(tmp_path):
    run, flat = train(tmp_path, "sac", "Pendulum-v1")
    assert main(["train", "--resume", str(run), "--steps", "120", "--no-progress"]) == 0
    assert afterstate_rl.load(run).env_step == 120
    assert afterstate_rl.load(run, "step_000000000060").env_step == 60
    with pytest.raises(CheckpointError, match=r"has no checkpoint step_7; its checkpoints: step_000000000060, step_000000000120"):
        afterstate_rl.load(run, "step_7")


def test_a_paintgym_agent_predicts_strokes_in_the_envs_units(tmp_path):
    paint = {"canvas_size": 32, "dataset_limit": 48, "num_envs": 2, "max_episode_steps": 5, "batch_size": 8, "hidden_sizes": [16, 16],
             "buffer_size": 500, "warmup_steps": 20, "eval_episodes": 2, "eval_interval": 30, "checkpoint_interval": 30,
             "log_interval": 30, "progress": False}
    run = tmp_path / "paint"
    assert main(["train", "--algo", "ddpg", "--env", "afterstate_rl/PaintGym-v0", "--steps", "30", "--run-dir", str(run), *as_sets(paint)]) == 0
    record = evaluate_run(run, episodes=2)
    agent = afterstate_rl.load(run)
    assert agent.evaluate(2).returns.tolist() == record["returns"]
    env = agent.make_env(2)
    obs, _ = env.reset(seed=0)
    strokes = agent.predict(obs)
    assert strokes.shape == (2, *env.single_action_space.shape) and strokes.min() >= 0.0 and strokes.max() <= 1.0
    assert agent.predict({k: v[0] for k, v in obs.items()}).shape == env.single_action_space.shape
    env.close()
