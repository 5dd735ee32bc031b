"""Learners on a GPU under Ray, against the same runs with CPU learners, on one machine.

AS-SAC on HalfCheetah-v5 (batch 256, [256, 256]) and AS-DDPG on PaintGym (configs/paint-synthetic.yaml,
64×64, the cVAE), each through `--runtime ray` with 2 env workers: once with both learners on
CPU, once with `policy_learner_gpus` and `model_learner_gpus` at `--gpus` each (fractions of one
GPU). Prints policy updates/s and env steps/s over the window after warm-up, the device each
learner reported, and the ratio GPU / CPU.

    python benchmarks/ray_gpu.py [--gpus 0.5] [--steps 4000] [--paint-steps 2400] [--json out.json]

`--gpus 0` runs both passes on CPU (a check of the script on a machine without a GPU).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import ray
import yaml
from ray_throughput import HALFCHEETAH, PAINT_PRESET, window_rates

from afterstate_rl.distributed import RunConfig
from afterstate_rl.distributed.config import flatten_yaml
from afterstate_rl.distributed.ray_runtime import RayRuntime


def one_run(base: dict, gpus: float, after: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        config = RunConfig.from_flat({**base, "runtime": "ray", "num_workers": 2, "policy_learner_gpus": gpus, "model_learner_gpus": gpus})
        runtime = RayRuntime(config, Path(tmp))
        runtime.run()
        placed = next((e for e in runtime.events if e["event"] == "actors placed"), {})
        return {**window_rates(Path(tmp), after), "learners": placed.get("learners")}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--gpus", type=float, default=0.5, help="GPU share of each learner")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--paint-steps", type=int, default=2400)
    parser.add_argument("--json")
    args = parser.parse_args()
    ray.init(num_cpus=os.cpu_count(), num_gpus=1 if args.gpus else 0, include_dashboard=False)
    common = {"eval_episodes": 1, "progress": False, "warmup_steps": 1000}
    vector = {**HALFCHEETAH, **common, "total_steps": args.steps, "eval_interval": 10 * args.steps, "eval_max_episode_steps": 10,
              "log_interval": 256, "checkpoint_interval": 10 * args.steps}
    paint = {**flatten_yaml(yaml.safe_load(Path(PAINT_PRESET).read_text()), PAINT_PRESET), **common, "total_steps": args.paint_steps,
             "eval_interval": 10 * args.paint_steps, "log_interval": 128, "checkpoint_interval": 10 * args.paint_steps}
    results: dict = {"date": time.strftime("%Y-%m-%d"), "gpus_per_learner": args.gpus}
    for name, base, after in (("as-sac-halfcheetah", vector, 1500), ("as-ddpg-paintgym", paint, 1200)):
        results[name] = {"cpu": one_run(base, 0.0, after), "gpu": one_run(base, args.gpus, after)}
        cpu, gpu = results[name]["cpu"], results[name]["gpu"]
        print(f"{name}: CPU learners {cpu['updates_per_s']:.1f} updates/s, {cpu['env_steps_per_s']:.0f} env steps/s; "
              f"GPU learners ({gpu['learners']}) {gpu['updates_per_s']:.1f} updates/s, {gpu['env_steps_per_s']:.0f} env steps/s: "
              f"{gpu['updates_per_s'] / cpu['updates_per_s']:.2f}x")
    ray.shutdown()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
