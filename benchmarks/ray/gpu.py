"""Learners on a GPU under Ray, against the same runs with CPU learners, on one machine.

AS-SAC on HalfCheetah-v5 (batch 256, [256, 256]) and AS-DDPG on PaintGym (configs/paint-synthetic.yaml,
64×64, the cVAE), each through `--runtime ray` with 2 env workers: once with both learners on
CPU, once with `policy_learner_gpus` and `model_learner_gpus` at `--gpus` each (fractions of one
GPU). Prints policy updates/s and env steps/s over the window after warm-up, the device each
learner reported, and the ratio GPU / CPU.

    python -m benchmarks.ray.gpu [--gpus 0.5] [--steps 4000] [--paint-steps 2400] [--json out.json]
    python -m benchmarks.ray.gpu --tiny --gpus 0 --json /tmp/g.json   # the smoke test: CPU only, tiny runs

`--gpus 0` runs both passes on CPU (a check of the script on a machine without a GPU).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import yaml
from afterstate_rl.run import RunConfig
from afterstate_rl.run.config import flatten_yaml
from afterstate_rl.distributed.ray_runtime import RayRuntime

from benchmarks.harness import finish, parse, parser
from benchmarks.ray.throughput import (
    HALFCHEETAH,
    PAINT_PRESET,
    TINY_RUN,
    ray_started,
    window_rates,
)


def one_run(base: dict, gpus: float, after: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        config = RunConfig.from_flat({**base, "runtime": "ray", "num_workers": 2, "policy_learner_gpus": gpus, "model_learner_gpus": gpus})
        runtime = RayRuntime(config, Path(tmp))
        runtime.run()
        placed = next((e for e in runtime.events if e["event"] == "actors placed"), {})
        return {**window_rates(Path(tmp), after), "learners": placed.get("learners")}


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("--gpus", type=float, default=0.5, help="GPU share of each learner")
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--paint-steps", type=int, default=2400)
    args = parse(p, argv, __spec__.name)
    if args.tiny and args.gpus:
        p.error("--tiny is the CPU smoke test: give --gpus 0")
    with ray_started(os.cpu_count(), num_gpus=1 if args.gpus else 0):
        return measure(args)


def measure(args) -> dict:
    common = {"eval_episodes": 1, "progress": False, "warmup_steps": 1000}
    vector = {**HALFCHEETAH, **common, "total_steps": args.steps, "eval_interval": 10 * args.steps, "eval_max_episode_steps": 10,
              "log_interval": 256, "checkpoint_interval": 10 * args.steps}
    paint = {**flatten_yaml(yaml.safe_load(Path(PAINT_PRESET).read_text()), PAINT_PRESET), **common, "total_steps": args.paint_steps,
             "eval_interval": 10 * args.paint_steps, "log_interval": 128, "checkpoint_interval": 10 * args.paint_steps}
    cases = [("as-sac-halfcheetah", vector, 1500), ("as-ddpg-paintgym", paint, 1200)]
    if args.tiny:  # HalfCheetah only, a few hundred env steps
        cases = [("as-sac-halfcheetah", {**vector, **TINY_RUN, "total_steps": 400}, 160)]
    results: dict = {"gpus_per_learner": args.gpus, "tiny": args.tiny}
    for name, base, after in cases:
        results[name] = {"cpu": one_run(base, 0.0, after), "gpu": one_run(base, args.gpus, after)}
        cpu, gpu = results[name]["cpu"], results[name]["gpu"]
        print(f"{name}: CPU learners {cpu['updates_per_s']:.1f} updates/s, {cpu['env_steps_per_s']:.0f} env steps/s; "
              f"GPU learners ({gpu['learners']}) {gpu['updates_per_s']:.1f} updates/s, {gpu['env_steps_per_s']:.0f} env steps/s: "
              f"{gpu['updates_per_s'] / cpu['updates_per_s']:.2f}x")
    return finish(args, results)


if __name__ == "__main__":
    main()
