"""PaintGym at the paper's scale, for planning a full run's cost: env steps/s, updates/s and peak
GPU memory of a short AS-DDPG run (128×128, 5 strokes per step, ResNet-18 actor and critic, cVAE).
One prepared script of a few minutes for a GPU machine; it uses the embedded synthetic targets,
so it needs no data set there.

    python benchmarks/paint_gpu.py --device cuda --out benchmarks/results/paint_gpu.json
    python benchmarks/paint_gpu.py --device cpu --canvas 32 --updates 5    # a smoke test of the script
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from afterstate_rl.distributed import LocalRuntime, RunConfig
from afterstate_rl.distributed.config import flatten_yaml

PRESET = "configs/paint-mnist.yaml"  # the paper-scale preset; the data set is swapped for synthetic targets


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--canvas", type=int, default=128)
    parser.add_argument("--updates", type=int, default=200)
    parser.add_argument("--algo", default="as-ddpg")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/paint_gpu.json"))
    args = parser.parse_args()
    flat = flatten_yaml(yaml.safe_load(Path(PRESET).read_text()), PRESET)
    flat.update(dataset="synthetic", data_path=None, dataset_limit=500, canvas_size=args.canvas, device=args.device,
                algo=args.algo, progress=False, warmup_steps=flat["num_envs"] * 20, buffer_size=20_000)
    run_dir = Path("/tmp/paint_gpu_run")
    shutil.rmtree(run_dir, ignore_errors=True)
    runtime = LocalRuntime(RunConfig.from_flat(flat), run_dir)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    start = time.perf_counter()
    for _ in range(20):  # warm-up steps: random strokes
        runtime.collect(1)
    random_rate = runtime.env_step / (time.perf_counter() - start)
    window = type("W", (), {"losses": {}, "loss_count": 0})()
    runtime._update(window)  # compile/cudnn autotune outside the timing
    sync()
    start = time.perf_counter()
    for _ in range(args.updates):
        runtime._update(window)
    sync()
    update_rate = args.updates / (time.perf_counter() - start)
    steps_before, start = runtime.env_step, time.perf_counter()
    for _ in range(20):  # policy steps
        runtime.collect(1)
    sync()
    policy_rate = (runtime.env_step - steps_before) / (time.perf_counter() - start)
    result = {"date": time.strftime("%Y-%m-%d"), "device": torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu",
              "algo": args.algo, "canvas": args.canvas, "num_envs": runtime.env.num_envs, "batch_size": runtime.config.algo.batch_size,
              "strokes_per_step": runtime.config.task.strokes_per_step, "encoder": runtime.config.algo.encoder,
              "random_env_steps_per_s": random_rate, "policy_env_steps_per_s": policy_rate, "updates_per_s": update_rate,
              "peak_gpu_memory_gib": torch.cuda.max_memory_allocated() / 2**30 if args.device.startswith("cuda") else None}
    print(json.dumps(result, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
