"""PaintGym at the paper's scale, for planning a full run's cost: env steps/s, updates/s and peak
GPU memory of a short AS-DDPG run (128×128, 5 strokes per step, ResNet-18 actor and critic, cVAE).
One prepared script of a few minutes for a GPU machine; it uses the embedded synthetic targets,
so it needs no data set there.

    python -m benchmarks.paint.gpu --device cuda --json benchmarks/results/paint_gpu.json
    python -m benchmarks.paint.gpu --tiny --json /tmp/paint_gpu.json    # the smoke test: CPU, 32×32, 2 updates
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from afterstate_rl.run import LocalRuntime, RunConfig
from afterstate_rl.run.config import flatten_yaml

from benchmarks.harness import finish, parse, parser, rate_of

PRESET = "configs/paint-mnist.yaml"  # the paper-scale preset; the data set is swapped for synthetic targets


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__, json_default="benchmarks/results/paint_gpu.json")
    p.add_argument("--device", default="cuda")
    p.add_argument("--canvas", type=int, default=128)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--algo", default="as-ddpg")
    args = parse(p, argv, __spec__.name)
    flat = flatten_yaml(yaml.safe_load(Path(PRESET).read_text()), PRESET)
    if args.tiny:
        args.device, args.canvas, args.updates = "cpu", 32, 1
        flat.update(num_envs=2, batch_size=4)
    flat.update(dataset="synthetic", data_path=None, dataset_limit=24 if args.tiny else 500, canvas_size=args.canvas, device=args.device,
                algo=args.algo, progress=False, warmup_steps=flat["num_envs"] * (2 if args.tiny else 20), buffer_size=2_000 if args.tiny else 20_000)
    with tempfile.TemporaryDirectory() as run_dir:
        return measure(args, flat, Path(run_dir))


def measure(args, flat: dict, run_dir: Path) -> dict:
    runtime = LocalRuntime(RunConfig.from_flat(flat), run_dir)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    steps = 2 if args.tiny else 20
    start = time.perf_counter()
    for _ in range(steps):  # warm-up steps: random strokes
        runtime.collect(1)
    random_rate = runtime.env_step / (time.perf_counter() - start)
    rng, batch_size = np.random.default_rng(0), runtime.config.algo.batch_size
    update = rate_of(lambda: runtime.agent.update(runtime.replay.sample(batch_size, rng).to(args.device)), sync=sync)  # as the runtime's loop
    update(1)  # compile/cudnn autotune outside the timing
    update_rate = update(args.updates)
    steps_before, start = runtime.env_step, time.perf_counter()
    for _ in range(steps):  # policy steps
        runtime.collect(1)
    sync()
    policy_rate = (runtime.env_step - steps_before) / (time.perf_counter() - start)
    result = {"tiny": args.tiny, "device": torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu",
              "algo": args.algo, "canvas": args.canvas, "num_envs": runtime.env.num_envs, "batch_size": runtime.config.algo.batch_size,
              "strokes_per_step": runtime.config.task.paint.strokes_per_step, "encoder": runtime.config.algo.encoder,
              "random_env_steps_per_s": random_rate, "policy_env_steps_per_s": policy_rate, "updates_per_s": update_rate,
              "peak_gpu_memory_gib": torch.cuda.max_memory_allocated() / 2**30 if args.device.startswith("cuda") else None}
    print(json.dumps(result, indent=1))
    return finish(args, result)


if __name__ == "__main__":
    main()
