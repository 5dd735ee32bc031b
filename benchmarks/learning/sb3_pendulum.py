"""Stable-Baselines3 SAC on Pendulum-v1 with the settings of configs/pendulum.yaml, the reference
beside `afterstate sweep configs/sweeps/pendulum-cpu.yaml` (the sweep runs this project's
algorithms only): 16 envs of 100-step training episodes, 16 gradient steps per vector step (one
per env step), lr 1e-3, batch 256, replay 500K, γ 0.99, 1,000 warm-up steps, [256, 256]; every 1K
env steps evaluated by this project's evaluation (10 deterministic episodes of 200 steps, the
same initial states as the sweep's runs). One seed per call; needs `pip install -e '.[benchmarks]'`.

    for s in 0 1 2 3 4; do python -m benchmarks.learning.sb3_pendulum --seed $s --json runs/pendulum-sb3/sb3-sac-s$s.json; done
"""

from __future__ import annotations

import time

from benchmarks.harness import finish, parse, parser


def run_sb3(seed: int, steps: int, eval_every: int, warmup: int, eval_episodes: int) -> dict:
    import gymnasium as gym
    import torch
    from afterstate_rl.run.folder import EVAL_SEED_OFFSET
    from afterstate_rl.envs import TaskConfig, make_eval_vector
    from afterstate_rl.envs.kinds import evaluate_vector
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    env = make_vec_env(lambda: gym.make("Pendulum-v1", max_episode_steps=100), n_envs=16, seed=seed)
    model = SAC("MlpPolicy", env, learning_rate=1e-3, buffer_size=500_000, batch_size=256, gamma=0.99,
                learning_starts=warmup, train_freq=1, gradient_steps=16, policy_kwargs={"net_arch": [256, 256]},
                device="cpu", seed=seed)
    eval_env = make_eval_vector(TaskConfig(env="Pendulum-v1"), eval_episodes, seed + EVAL_SEED_OFFSET)

    def act(obs):  # SB3 acts in Pendulum's [-2, 2] torque units; our eval env takes [-1, 1]
        return model.predict(obs, deterministic=True)[0] / 2.0

    eval_steps, returns = [], []
    start = time.perf_counter()
    while model.num_timesteps < steps:
        model.learn(total_timesteps=eval_every, reset_num_timesteps=False)
        eval_steps.append(int(model.num_timesteps))
        returns.append(float(evaluate_vector(act, eval_env, seed + EVAL_SEED_OFFSET).mean()))
    return {"variant": "sb3-sac", "seed": seed, "wall_s": time.perf_counter() - start, "steps": eval_steps, "returns": returns}


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=10_000)
    args = parse(p, argv, __spec__.name)
    sizes = {"eval_every": 1_000, "warmup": 1_000, "eval_episodes": 10}
    if args.tiny:
        args.steps, sizes = 64, {"eval_every": 32, "warmup": 16, "eval_episodes": 2}
    result = run_sb3(args.seed, args.steps, **sizes)
    print(f"sb3-sac seed {args.seed}: final {result['returns'][-1]:.1f} in {result['wall_s']:.0f} s")
    return finish(args, {"tiny": args.tiny, **sizes, **result})


if __name__ == "__main__":
    main()
