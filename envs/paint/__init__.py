"""PaintGym: paint a target image with quadratic Bézier strokes (paper section 4.2).

`renderer` rasterises strokes (batched torch, differentiable; an OpenCV reference), `datasets`
loads target images, `env` is the environment (single and natively batched), registered with
Gymnasium as ``afterstate_rl/PaintGym-v0``.
"""

import gymnasium as gym

from afterstate_rl.envs.paint.datasets import DATASETS, DatasetError, ImageSet, load_images
from afterstate_rl.envs.paint.env import (
    ENV_ID,
    REWARDS,
    PaintEnv,
    PaintVectorEnv,
    l2_distance,
    l2_reward,
    observation_planes,
    planes_dynamics,
    next_planes,
    next_step_plane,
    planes_terminated,
    quantise,
    planes_reward,
    planes_transition_reward,
    save_grid,
)
from afterstate_rl.envs.paint.renderer import STROKE_DIM, render, render_reference
from afterstate_rl.envs.paint.wgan import WGANReward

if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=PaintEnv, vector_entry_point=PaintVectorEnv)

__all__ = [
    "DATASETS", "DatasetError", "ENV_ID", "REWARDS", "ImageSet", "PaintEnv", "PaintVectorEnv", "STROKE_DIM", "l2_distance",
    "l2_reward", "load_images", "next_planes", "observation_planes", "planes_dynamics", "planes_reward", "planes_terminated", "quantise", "next_step_plane", "planes_transition_reward", "render", "render_reference", "save_grid", "WGANReward",
]
