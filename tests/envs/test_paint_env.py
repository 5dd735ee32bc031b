"""PaintGym: the torch renderer against the OpenCV reference, gradients, rewards, the env API."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from afterstate_rl.envs.paint import (
    ENV_ID,
    PaintVectorEnv,
    observation_planes,
    planes_dynamics,
    planes_terminated,
    planes_reward,
    render,
    render_reference,
)


def _random_strokes(rng, n):
    return rng.uniform(0, 1, (n, 13)).astype(np.float32)


@pytest.mark.parametrize("size", [32, 64])
def test_torch_renderer_agrees_with_opencv_reference(size):
    rng = np.random.default_rng(size)
    strokes = _random_strokes(rng, 64)
    canvas = rng.uniform(0, 1, (64, size, size, 3)).astype(np.float32)
    reference = np.stack([render_reference(c, s) for c, s in zip(canvas, strokes)])
    ours = render(torch.from_numpy(canvas).permute(0, 3, 1, 2), torch.from_numpy(strokes)).permute(0, 2, 3, 1).numpy()
    error = np.abs(ours - reference)
    # Stated agreement: mean absolute difference under 0.01 (canvas values in [0, 1]); the two
    # differ only along anti-aliased edges and where opacity varies along a stroke (the reference
    # takes the opacity of the last disc covering a pixel, the torch renderer the nearest point's),
    # so under 3% of the values differ by more than 0.1.
    assert error.mean() < 0.01, error.mean()
    assert (error > 0.1).mean() < 0.03
    changed = np.abs(reference - canvas).max(-1) > 0.05
    assert changed.mean() > 0.1  # the strokes really painted something


def test_straight_stroke_has_the_documented_geometry():
    # Horizontal stroke along row y = 0.5·31 = 15.5, from x = 0.25·31 to 0.75·31, radius 0.5 + 0.25·8 = 2.5 px.
    stroke = torch.tensor([[0.25, 0.5, 0.5, 0.5, 0.75, 0.5, 0.25, 1.0, 0.25, 1.0, 1.0, 0.0, 0.0]])
    out = render(torch.zeros(1, 3, 32, 32), stroke)[0]
    column = out[0, :, 16]
    assert torch.all(column[14:18] > 0.99) and torch.all(column[:12] == 0) and torch.all(column[20:] == 0)
    assert out[0, 15, 3] == 0 and out[0, 15, 28] == 0  # beyond the end caps (7.75 − 2.5, 23.25 + 2.5)
    assert torch.all(out[1:] == 0)  # pure red
    assert out[0, 15, 8] > 0.99 and out[0, 15, 23] > 0.99


def test_gradients_reach_every_stroke_parameter():
    target = torch.rand(2, 3, 32, 32)
    strokes = torch.tensor([[0.2, 0.3, 0.5, 0.9, 0.8, 0.4, 0.3, 0.4, 0.5, 0.9, 0.2, 0.6, 0.9],
                            [0.7, 0.2, 0.1, 0.5, 0.3, 0.8, 0.6, 0.8, 0.2, 0.3, 0.9, 0.1, 0.4]], requires_grad=True)
    canvas = torch.rand(2, 3, 32, 32, requires_grad=True)
    loss = (render(canvas, strokes) - target).pow(2).mean()
    loss.backward()
    assert torch.isfinite(strokes.grad).all() and torch.isfinite(canvas.grad).all()
    assert (strokes.grad.abs() > 0).all(), strokes.grad
    # The gradient is the loss's: a small step against it lowers the loss.
    with torch.no_grad():
        lower = (render(canvas, strokes - 1e-3 * strokes.grad.sign()) - target).pow(2).mean()
    assert lower < loss


def _square_target(size=32):
    target = np.zeros((1, size, size, 3), np.uint8)
    target[0, 8:24, 8:24, 0] = 255  # a red square on black
    return target


def _stroke_over_square(colour):
    return np.array([[0.35, 0.5, 0.5, 0.5, 0.65, 0.5, 0.3, 1.0, 0.3, 1.0, *colour]], np.float32)


def test_painting_the_targets_colour_where_it_is_gains_and_painting_over_it_loses():
    env = PaintVectorEnv(1, images=_square_target(), episode_steps=5)
    env.reset(seed=0)
    _, good, *_ = env.step(_stroke_over_square([1.0, 0.0, 0.0]))
    assert good[0] > 0
    _, bad, *_ = env.step(_stroke_over_square([0.0, 0.0, 1.0]))  # blue over the red it just painted
    assert bad[0] < 0


def test_single_env_passes_gymnasium_check_and_registers():
    env = gym.make(ENV_ID, canvas_size=16, dataset_limit=8, episode_steps=3)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert obs["canvas"].shape == (16, 16, 3) and obs["canvas"].max() == 0 and obs["step"] == 0
    for t in range(3):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert terminated and not truncated and obs["step"] == 3 and obs["canvas"].max() > 0  # the horizon is terminal


def test_vector_env_autoresets_in_the_same_step_and_keeps_the_final_canvas():
    env = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", canvas_size=16, dataset_limit=8, episode_steps=2)
    assert isinstance(env, PaintVectorEnv)
    obs, info = env.reset(seed=0)
    env.step(env.action_space.sample())
    obs, reward, terminated, truncated, info = env.step(np.ones((3, 13), np.float32))  # opaque white, full width
    assert terminated.all() and not truncated.any()
    assert (obs["step"] == 0).all() and obs["canvas"].max() == 0  # the new episodes
    assert (info["final_obs"]["step"] == 2).all() and info["final_obs"]["canvas"].max() == 255


def test_ground_truth_planes_model_matches_the_env_step():
    env = PaintVectorEnv(4, canvas_size=32, dataset_limit=16, episode_steps=10)
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(2):  # a non-blank canvas
        obs, *_ = env.step(_random_strokes(rng, 4))
    action01 = _random_strokes(rng, 4)
    planes = observation_planes(torch.from_numpy(obs["canvas"]), torch.from_numpy(obs["target"]), torch.from_numpy(obs["step"]), 10)
    next_obs, reward, *_ = env.step(action01)
    action = torch.from_numpy(action01) * 2 - 1  # the agents' normalised actions
    predicted = planes_dynamics(planes, action, 10)
    actual = observation_planes(torch.from_numpy(next_obs["canvas"]), torch.from_numpy(next_obs["target"]), torch.from_numpy(next_obs["step"]), 10)
    assert torch.equal(predicted, actual)  # the env's own transition, bit for bit (uint8 canvas, step plane)
    assert np.allclose(planes_reward(planes, action, 10).numpy(), reward, atol=1e-6)
    # ... and still differentiable in every stroke parameter (the rounding passes the gradient straight through).
    action = action.clone().requires_grad_(True)
    planes_dynamics(planes, action, 10)[:, :3].sum().backward()
    assert action.grad.abs().sum() > 0


def test_imagined_last_step_is_terminal():
    planes = torch.zeros(2, 7, 16, 16)
    planes[0, 6], planes[1, 6] = 8 / 10, 9 / 10  # steps 8 and 9 of a 10-step episode
    next_planes = planes_dynamics(planes, torch.zeros(2, 13), 10)
    assert planes_terminated(next_planes).tolist() == [False, True]


def test_gymnasium_makes_the_env_without_an_import_of_the_package_first():
    import subprocess
    import sys

    code = ("import gymnasium as gym; env = gym.make('afterstate_rl.envs:afterstate_rl/PaintGym-v0', canvas_size=16, dataset_limit=8); "
            "obs, _ = env.reset(seed=0); print(obs['canvas'].shape)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "(16, 16, 3)", done.stderr
