"""Learning curves on Pendulum-v1: every algorithm over several seeds, plus Stable-Baselines3 SAC.

Each run: the Table 4 Pendulum preset (16 parallel envs, 100-step training episodes, lr 1e-3,
batch 256, replay 500K, γ 0.99), 1,000 random warm-up steps, one update per env step, 10k env
steps; evaluation every 1k env steps on 10 deterministic episodes of Gymnasium's default 200
steps, so returns compare with other libraries. Stable-Baselines3 SAC runs with the same
settings (16 envs, 16 gradient steps per vector step, same learning rates, batch, buffer and
warm-up) and is evaluated by the same function on the same eval episodes.

    python -m benchmarks.learning.pendulum --seeds 5 --jobs 2 --out benchmarks/results/learning
    python -m benchmarks.learning.pendulum --report --out benchmarks/results/learning   # table only
    python -m benchmarks.learning.pendulum --seeds 5 --jobs 1 --variants as-sac-ray   # Ray parity; one at a time

Reports per algorithm: final eval return mean ± std over seeds, env steps to first reach a
mean eval return of -200 (mean ± std over the seeds that reach it, and how many do), and the
early area: the mean eval return over the evaluations from 1k to 5k env steps.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from benchmarks.learning.sweep import missing_runs, run_all, sweep_parser

# The as-* variants here are the AR forms (reward_in_actor=True, written out): the results in
# BENCHMARKS.md were recorded with them, and label them AS-SAC-AR etc. The paper's base form is
# the code default; for the paper's names and new sweeps use `afterstate sweep`.
AR = {"reward_in_actor": True}
VARIANTS = {
    "sac": {"algo": "sac"},
    "as-sac": {"algo": "as-sac", **AR},
    "as-sac-gt": {"algo": "as-sac", "models": "ground-truth", **AR},
    "td3": {"algo": "td3"},
    "as-td3": {"algo": "as-td3", **AR},
    "ddpg": {"algo": "ddpg"},
    "as-ddpg": {"algo": "as-ddpg", **AR},
    # Learning parity of the distributed runtime: AS-SAC through Ray actors (2 env workers, the
    # rate limiter at the same 1 update per env step), against "as-sac" on the local runtime.
    "as-sac-ray": {"algo": "as-sac", "runtime": "ray", **AR},
    # The bfloat16 check: the learners' matmuls in bfloat16 (fp32_precision bf16) must learn as float32 does.
    "sac-bf16": {"algo": "sac", "fp32_precision": "bf16"},
    "as-sac-bf16": {"algo": "as-sac", "fp32_precision": "bf16", **AR},
}
THRESHOLD = -200.0
EVAL_EVERY = 1_000
PRESET = "configs/pendulum.yaml"


def run_ours(variant: str, seed: int, out: Path, steps: int) -> dict:
    import torch
    import yaml
    from afterstate_rl.distributed import LocalRuntime, RunConfig
    from afterstate_rl.distributed.config import compose_preset, flatten_yaml

    torch.set_num_threads(1)
    preset = flatten_yaml(yaml.safe_load(Path(PRESET).read_text()), PRESET)
    flat, _ = compose_preset(preset, {**VARIANTS[variant], "seed": seed, "total_steps": steps, "eval_interval": EVAL_EVERY,
                                      "progress": False, "checkpoint_interval": steps, "keep_checkpoints": 1})
    run_dir = out / f"{variant}-s{seed}"
    config = RunConfig.from_flat(flat)
    start = time.perf_counter()
    if config.runtime.runtime == "ray":
        from afterstate_rl.distributed.ray_runtime import RayRuntime

        RayRuntime(config, run_dir).run()
    else:
        LocalRuntime(config, run_dir).run()
    curve = [json.loads(p.read_text()) for p in sorted((run_dir / "eval").glob("step_*.json"))]
    return {"variant": variant, "seed": seed, "wall_s": time.perf_counter() - start,
            "steps": [c["env_step"] for c in curve], "returns": [c["mean"] for c in curve]}


def run_sb3(seed: int, steps: int) -> dict:
    import gymnasium as gym
    import torch
    from afterstate_rl.distributed.run_folder import EVAL_SEED_OFFSET
    from afterstate_rl.envs import TaskConfig, make_eval_vector
    from afterstate_rl.envs.kinds import evaluate_vector
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    env = make_vec_env(lambda: gym.make("Pendulum-v1", max_episode_steps=100), n_envs=16, seed=seed)
    model = SAC("MlpPolicy", env, learning_rate=1e-3, buffer_size=500_000, batch_size=256, gamma=0.99,
                learning_starts=1_000, train_freq=1, gradient_steps=16, policy_kwargs={"net_arch": [256, 256]},
                device="cpu", seed=seed)
    eval_env = make_eval_vector(TaskConfig(env="Pendulum-v1"), 10, seed + EVAL_SEED_OFFSET)

    def act(obs):  # SB3 acts in Pendulum's [-2, 2] torque units; our eval env takes [-1, 1]
        return model.predict(obs, deterministic=True)[0] / 2.0

    eval_steps, returns = [], []
    start = time.perf_counter()
    while model.num_timesteps < steps:
        model.learn(total_timesteps=EVAL_EVERY, reset_num_timesteps=False)
        eval_steps.append(int(model.num_timesteps))
        returns.append(float(evaluate_vector(act, eval_env, seed + EVAL_SEED_OFFSET).mean()))
    return {"variant": "sb3-sac", "seed": seed, "wall_s": time.perf_counter() - start, "steps": eval_steps, "returns": returns}


def _job(args: tuple[str, int, str, int]) -> dict:
    variant, seed, out, steps = args
    out_path = Path(out)
    result = run_sb3(seed, steps) if variant == "sb3-sac" else run_ours(variant, seed, out_path, steps)
    (out_path / f"{variant}-s{seed}.json").write_text(json.dumps(result))
    print(f"{variant} seed {seed}: final {result['returns'][-1]:.1f} in {result['wall_s']:.0f} s", flush=True)
    return result


def first_reach(steps: list[int], returns: list[float]) -> int | None:
    return next((s for s, r in zip(steps, returns) if r >= THRESHOLD), None)


def report(out: Path) -> str:
    rows = {}
    for path in sorted(out.glob("*-s*.json")):
        r = json.loads(path.read_text())
        rows.setdefault(r["variant"], []).append(r)
    lines = ["| algorithm | seeds | final return | steps to -200 (reached) | early area 1k-5k | wall s/run |",
             "|---|---|---|---|---|---|"]
    for variant in [*VARIANTS, "sb3-sac"]:
        runs = rows.get(variant)
        if not runs:
            continue
        final = np.array([r["returns"][-1] for r in runs])
        reach = [first_reach(r["steps"], r["returns"]) for r in runs]
        reached = [s for s in reach if s is not None]
        early = np.array([np.mean([v for s, v in zip(r["steps"], r["returns"]) if 1_000 <= s <= 5_100]) for r in runs])
        within_4k = sum(s <= 4_100 for s in reached)
        reach_text = (f"{np.mean(reached):.0f} ± {np.std(reached):.0f} ({len(reached)}/{len(runs)}; ≤4k: {within_4k})"
                      if reached else f"never (0/{len(runs)})")
        lines.append(f"| {variant} | {len(runs)} | {final.mean():.1f} ± {final.std():.1f} | {reach_text} | "
                     f"{early.mean():.1f} ± {early.std():.1f} | {np.mean([r['wall_s'] for r in runs]):.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = sweep_parser(5, 10_000, [*VARIANTS, "sb3-sac"], "benchmarks/results/learning")
    args = parser.parse_args()
    if not args.report:
        todo = missing_runs(args)
        if args.jobs > 1 and any(VARIANTS.get(v, {}).get("runtime") == "ray" for v, *_ in todo):
            parser.error("Ray variants start their own 2-CPU Ray instance each: run them with --jobs 1")
        run_all(_job, todo, args.jobs)
    print(report(args.out))


if __name__ == "__main__":
    main()
