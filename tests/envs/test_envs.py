import gymnasium as gym
import numpy as np
import pytest
import torch

from afterstate_rl.envs import TASKS, TaskConfig, make_vector, real_next_obs, task_spec
from afterstate_rl.envs.pendulum_gt import pendulum_dynamics, pendulum_reward


def test_ground_truth_pendulum_matches_gymnasium():
    env = gym.make("Pendulum-v1").unwrapped
    rng = np.random.default_rng(0)
    obs_list, act_list, next_list, rew_list = [], [], [], []
    for _ in range(500):
        env.reset(seed=int(rng.integers(1 << 30)))
        env.state = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-8, 8)])
        obs = env._get_obs()
        action = rng.uniform(-1.2, 1.2, size=1)  # beyond ±1 too: the torque clip must match
        next_obs, reward, *_ = env.step(2.0 * action)
        obs_list.append(obs), act_list.append(action), next_list.append(next_obs), rew_list.append(reward)
    obs = torch.tensor(np.array(obs_list), dtype=torch.float64)
    act = torch.tensor(np.array(act_list), dtype=torch.float64)
    assert torch.allclose(pendulum_dynamics(obs, act), torch.tensor(np.array(next_list), dtype=torch.float64), atol=1e-5)
    assert torch.allclose(pendulum_reward(obs, act), torch.tensor(rew_list, dtype=torch.float64), atol=1e-5)


def test_ground_truth_pendulum_is_differentiable():
    action = torch.zeros(4, 1, requires_grad=True)
    obs = torch.tensor([[1.0, 0.0, 0.0]] * 4)
    (pendulum_dynamics(obs, action)[:, 2].sum() + pendulum_reward(obs, action).sum()).backward()
    assert action.grad.abs().sum() > 0


@pytest.mark.parametrize("task_id", ["Hopper-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5", "HalfCheetah-v5"])
def test_known_termination_matches_env(task_id):
    env = gym.make(task_id)
    fn = task_spec(task_id).termination_fn
    rng = np.random.default_rng(0)
    seen_terminal = 0
    obs, _ = env.reset(seed=0)
    for _ in range(300):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape) * env.action_space.high)
        predicted = bool(fn(torch.as_tensor(obs, dtype=torch.float64)[None])[0])
        assert predicted == terminated
        seen_terminal += terminated
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(1000)))
    if task_id in ("Hopper-v5", "Walker2d-v5", "Humanoid-v5"):
        assert seen_terminal > 0  # random actions make them fall: the check saw both cases


def test_make_vector_every_task_normalises_actions():
    for task_id, spec in TASKS.items():
        if spec.candidates is not None:  # RecSim's actions are candidate indices: nothing to rescale
            continue
        env = make_vector(task_id, 2, seed=0)
        assert env.num_envs == 2
        assert np.all(env.single_action_space.low == -1) and np.all(env.single_action_space.high == 1)
        env.close()


def test_same_step_autoreset_recovers_real_next_obs():
    """Every vector step is a transition: at an episode end the real s₁ is in final_obs."""
    env = make_vector("Pendulum-v1", 3, seed=0, max_episode_steps=5)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for t in range(12):
        action = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        next_obs, _, terminated, truncated, info = env.step(action)
        s1 = real_next_obs(next_obs, terminated, truncated, info)
        expected = pendulum_dynamics(torch.tensor(obs, dtype=torch.float64), torch.tensor(action, dtype=torch.float64)).numpy()
        assert np.allclose(s1, expected, atol=1e-5), f"step {t}: s1 is not the successor of s"
        assert truncated.all() == ((t + 1) % 5 == 0)
        obs = next_obs


def test_task_config_rejects_unknown_task():
    with pytest.raises(ValueError, match="unknown task 'CartPol-v1' \\(did you mean CartPole-v1.*Pendulum-v1"):
        TaskConfig(env="CartPol-v1")
    with pytest.raises(ValueError, match="env 'CartPole-v1' has action space Discrete"):  # registered, but not continuous control
        TaskConfig(env="CartPole-v1")
