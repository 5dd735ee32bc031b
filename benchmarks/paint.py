"""PaintGym speed and memory: the torch renderer against the OpenCV reference, env steps/s,
canvas-replay bytes per transition.

    python benchmarks/paint.py                 # writes benchmarks/results/paint.json
    python benchmarks/paint.py --device cuda   # the renderer on a GPU as well

Renderer: strokes/s of batches of 256 random strokes (uniform parameters, the hardest case: fat
strokes that span half the canvas) on random canvases, at 64×64 and 128×128, both renderers on
one thread (torch.set_num_threads(1), cv2.setNumThreads(1)), best of `--repeats`. Env: steps/s
of a uniformly random policy, the single env (gym.make) and the native vector env with B canvases.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import torch

from afterstate_rl.distributed.canvas_replay import CanvasReplay
from afterstate_rl.envs.paint import ENV_ID, PaintVectorEnv, load_images, render, render_reference


def best_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def renderer_rates(size: int, batch: int, repeats: int, device: str) -> dict:
    rng = np.random.default_rng(size)
    strokes = rng.uniform(0, 1, (batch, 13)).astype(np.float32)
    canvas = rng.uniform(0, 1, (batch, size, size, 3)).astype(np.float32)
    reference = best_time(lambda: [render_reference(c, s) for c, s in zip(canvas, strokes)], repeats)
    result = {"size": size, "batch": batch, "reference_strokes_per_s": batch / reference}
    c = torch.from_numpy(canvas).permute(0, 3, 1, 2).contiguous()
    s = torch.from_numpy(strokes)
    result["torch_cpu_strokes_per_s"] = batch / best_time(lambda: render(c, s), repeats)
    result["torch_cpu_vs_reference"] = result["torch_cpu_strokes_per_s"] / result["reference_strokes_per_s"]
    if device != "cpu":
        cd, sd = c.to(device), s.to(device)

        def on_device():
            render(cd, sd)
            torch.cuda.synchronize()

        result[f"torch_{device}_strokes_per_s"] = batch / best_time(on_device, repeats)
        result[f"torch_{device}_vs_reference"] = result[f"torch_{device}_strokes_per_s"] / result["reference_strokes_per_s"]
    return result


def env_rates(size: int, steps: int, images: np.ndarray) -> dict:
    single = gym.make(ENV_ID, images=images)
    single.reset(seed=0)
    single.action_space.seed(0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, _, truncated, _ = single.step(single.action_space.sample())
        if truncated:
            single.reset()
    result = {"size": size, "single_env_steps_per_s": steps / (time.perf_counter() - start)}
    for lanes in (16, 64):
        env = PaintVectorEnv(lanes, images=images)
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        actions = rng.uniform(0, 1, (steps // lanes + 1, lanes, 13)).astype(np.float32)
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        result[f"vector_{lanes}_env_steps_per_s"] = len(actions) * lanes / (time.perf_counter() - start)
    return result


def replay_memory(size: int) -> dict:
    shape = (size, size, 3)
    targets = np.zeros((4, *shape), np.uint8)
    budget = 16 * 2**30
    capacity = CanvasReplay.capacity_for_bytes(budget, shape, 13, 50, max_lanes=64)
    small = CanvasReplay(10_000, shape, 13, targets, episode_steps=50, max_lanes=64)  # the ring's fixed margin weighs more here
    return {"size": size, "canvas_bytes": int(np.prod(shape)), "naive_bytes_per_transition": 4 * int(np.prod(shape)),
            "capacity_in_16_GiB": capacity, "bytes_per_transition_at_16_GiB": budget / capacity,
            "bytes_per_transition_at_10k": small.bytes_per_transition}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--env-steps", type=int, default=2_000)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/paint.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    results = {"date": time.strftime("%Y-%m-%d"), "device": args.device, "torch_threads": 1, "renderer": [], "env": [], "replay": []}
    for size in (64, 128):
        results["renderer"].append(renderer_rates(size, 256, args.repeats, args.device))
        print(results["renderer"][-1], flush=True)
    for size in (64, 128):
        images = load_images("synthetic", None, size, limit=200).train
        results["env"].append(env_rates(size, args.env_steps, images))
        print(results["env"][-1], flush=True)
        results["replay"].append(replay_memory(size))
        print(results["replay"][-1], flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
