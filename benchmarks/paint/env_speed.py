"""PaintGym speed and memory: the torch renderer against the OpenCV reference, env steps/s,
canvas-replay bytes per transition.

    python -m benchmarks.paint.env_speed                 # writes benchmarks/results/paint.json
    python -m benchmarks.paint.env_speed --device cuda   # the renderer on a GPU as well

Renderer: strokes/s of batches of 256 random strokes (uniform parameters, the hardest case: fat
strokes that span half the canvas) on random canvases, at 64×64 and 128×128, both renderers on
one thread (torch.set_num_threads(1), cv2.setNumThreads(1)), median of `--repeats` interleaved
rounds (the figures of 2026-12-12 took the best of 5). Env: steps/s
of a uniformly random policy, the single env (gym.make) and the native vector env with B canvases.
"""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np
import torch
from afterstate_rl.replay.canvas import CanvasReplay
from afterstate_rl.envs.paint import (
    ENV_ID,
    PaintVectorEnv,
    load_images,
    render,
    render_reference,
)

from benchmarks.harness import finish, interleaved_medians, parse, parser, rate_of


def renderer_rates(size: int, batch: int, repeats: int, device: str) -> dict:
    """Strokes/s of the OpenCV reference and the torch renderer (and on `device`), interleaved rounds."""
    rng = np.random.default_rng(size)
    strokes = rng.uniform(0, 1, (batch, 13)).astype(np.float32)
    canvas = rng.uniform(0, 1, (batch, size, size, 3)).astype(np.float32)
    c = torch.from_numpy(canvas).permute(0, 3, 1, 2).contiguous()
    s = torch.from_numpy(strokes)
    runs = {"reference": rate_of(lambda: [render_reference(a, b) for a, b in zip(canvas, strokes)], batch),
            "torch_cpu": rate_of(lambda: render(c, s), batch)}
    if device != "cpu":
        cd, sd = c.to(device), s.to(device)
        runs[f"torch_{device}"] = rate_of(lambda: render(cd, sd), batch, torch.cuda.synchronize)
    rates = interleaved_medians(runs, 1, repeats, warmup=1)
    result = {"size": size, "batch": batch, **{f"{k}_strokes_per_s": v["median"] for k, v in rates.items()}}
    for name in runs:
        if name != "reference":
            result[f"{name}_vs_reference"] = result[f"{name}_strokes_per_s"] / result["reference_strokes_per_s"]
    return result


def env_rates(size: int, steps: int, images: np.ndarray) -> dict:
    """Env steps/s of a uniformly random policy: the single env, and the vector env with 16 and 64 lanes."""
    single = gym.make(ENV_ID, images=images)
    single.reset(seed=0)
    single.action_space.seed(0)

    def single_step() -> None:
        if single.step(single.action_space.sample())[3]:
            single.reset()

    runs = {"single_env": rate_of(single_step)}
    rng = np.random.default_rng(0)
    for lanes in (16, 64):
        env = PaintVectorEnv(lanes, images=images)
        env.reset(seed=0)
        actions = rng.uniform(0, 1, (lanes, 13)).astype(np.float32)
        runs[f"vector_{lanes}_env"] = rate_of(lambda env=env, actions=actions: env.step(actions), lanes)
    calls = {"single_env": steps, "vector_16_env": steps // 16 + 1, "vector_64_env": steps // 64 + 1}
    result = {"size": size}
    for name, run in runs.items():  # each its own number of calls: the same env steps for all
        result[f"{name}_steps_per_s"] = interleaved_medians({name: run}, calls[name], 1)[name]["median"]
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


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__, json_default="benchmarks/results/paint.json")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--env-steps", type=int, default=2_000)
    args = parse(p, argv, __spec__.name)
    sizes, batch, limit = ((32,), 8, 20) if args.tiny else ((64, 128), 256, 200)
    if args.tiny:
        args.repeats, args.env_steps = 1, 64
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    results = {"device": args.device, "torch_threads": 1, "tiny": args.tiny, "renderer": [], "env": [], "replay": []}
    for size in sizes:
        results["renderer"].append(renderer_rates(size, batch, args.repeats, args.device))
        print(results["renderer"][-1], flush=True)
    for size in sizes:
        images = load_images("synthetic", None, size, limit=limit).train
        results["env"].append(env_rates(size, args.env_steps, images))
        print(results["env"][-1], flush=True)
        results["replay"].append(replay_memory(size))
        print(results["replay"][-1], flush=True)
    return finish(args, results)


if __name__ == "__main__":
    main()
