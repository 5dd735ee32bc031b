"""The Ray runtime against the local one, and the replay actor against the in-process buffer.

1. Replay: insert and sample transitions/s for Humanoid-sized transitions (348-d observations,
   17-d actions, float32) and for 64×64×3 uint8 image transitions, through Ray calls to a
   ReplayActor (limiter off, MAX_INFLIGHT-style pipelining) against the same ReplayBuffer
   in this process.
2. Runtimes: HalfCheetah-v5 AS-SAC, batch 256, [256, 256]: env steps/s and policy updates/s of
   `--runtime local` and `--runtime ray` (2 workers, limiter at 1 update per env step), measured
   over the same window of env steps after warm-up; and the ray runtime with the limiter off
   against the raw vector-env rate.

3. PaintGym (`--paint`): configs/paint-synthetic.yaml (64×64, 16 envs, AS-DDPG with the cVAE, a
   quarter update per env step), env steps/s and policy updates/s of the local PaintRuntime and
   of the Ray runtime (2 env workers, replay actor with the canvas replay, model and policy
   learners), over the same window of env steps after warm-up.

    python benchmarks/ray_throughput.py [--steps 4000] [--json out.json]
    python benchmarks/ray_throughput.py --paint [--steps 2400] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import ray

from afterstate_rl.distributed import LocalRuntime, RunConfig
from afterstate_rl.distributed.ray_actors import ReplayActor
from afterstate_rl.distributed.ray_runtime import RayRuntime
from afterstate_rl.distributed.replay import ReplayBuffer

SHAPES = {
    "humanoid": {"obs": ((348,), np.float32), "action": ((17,), np.float32), "reward": ((), np.float32),
                 "next_obs": ((348,), np.float32), "terminated": ((), np.float32)},
    "image64": {"obs": ((64, 64, 3), np.uint8), "action": ((13,), np.float32), "reward": ((), np.float32),
                "next_obs": ((64, 64, 3), np.uint8), "terminated": ((), np.float32)},
}


def rows_for(fields: dict, n: int, rng: np.random.Generator) -> dict:
    return {k: (rng.integers(0, 255, (n, *s), dtype=np.uint8) if d == np.uint8 else rng.standard_normal((n, *s)).astype(d))
            for k, (s, d) in fields.items()}


def replay_rates(name: str, chunk: int = 1000, batch: int = 256, batches: int = 8, seconds: float = 4.0) -> dict:
    fields = SHAPES[name]
    rng = np.random.default_rng(0)
    rows = rows_for(fields, chunk, rng)
    capacity = 200_000 if name == "humanoid" else 50_000
    local = ReplayBuffer(capacity, fields)
    out = {}
    start, n = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        local.add(rows)
        n += chunk
    out["local_insert"] = n / (time.perf_counter() - start)
    start, n = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        local.sample(batch, rng, batches)
        n += batch * batches
    out["local_sample"] = n / (time.perf_counter() - start)

    actor = ReplayActor.remote(capacity, fields, None, batch, ("policy",), 0, tempfile.mkdtemp())
    ray.get(actor.stats.remote())
    rows_ref = ray.put(rows)  # the producer's chunk, put once as an env worker's would be shipped
    start, n, inflight = time.perf_counter(), 0, []
    while time.perf_counter() - start < seconds:
        inflight.append(actor.insert.remote(rows_ref))
        if len(inflight) >= 2:
            ray.get(inflight.pop(0))
            n += chunk
    ray.get(inflight)
    out["ray_insert"] = (n + chunk * len(inflight)) / (time.perf_counter() - start)
    start, n, inflight = time.perf_counter(), 0, []
    while time.perf_counter() - start < seconds:
        inflight.append(actor.sample.remote("policy", batch, batches))
        if len(inflight) >= 2:
            ray.get(inflight.pop(0))
            n += batch * batches
    ray.get(inflight)
    out["ray_sample"] = (n + batch * batches * len(inflight)) / (time.perf_counter() - start)
    ray.kill(actor)
    return out


def window_rates(run_dir: Path, after: int) -> dict:
    rows = [r for r in pq.read_table(run_dir / "metrics.parquet").to_pylist() if r["env_step"] >= after]
    first, last = rows[0], rows[-1]
    dt = last["wall_time"] - first["wall_time"]
    if len(rows) < 2 or dt <= 0:
        raise RuntimeError(f"{run_dir}: too few metrics rows after env step {after}; run longer")
    return {"env_steps_per_s": (last["env_step"] - first["env_step"]) / dt, "updates_per_s": (last["updates"] - first["updates"]) / dt}


def local_and_ray(local_runtime: type, base: dict, tmp: Path, after: int) -> dict:
    """Rates (window_rates after env step `after`) of `local_runtime` and of the Ray runtime with
    2 env workers, both on the flat config `base`."""
    local_runtime(RunConfig.from_flat(base), tmp / "local").run()
    RayRuntime(RunConfig.from_flat({**base, "runtime": "ray", "num_workers": 2}), tmp / "ray").run()
    return {"local": window_rates(tmp / "local", after), "ray": window_rates(tmp / "ray", after)}


def runtime_rates(steps: int) -> dict:
    base = {"env": "HalfCheetah-v5", "algo": "as-sac", "num_envs": 16, "total_steps": steps, "warmup_steps": 1000,
            "eval_interval": 10 * steps, "eval_episodes": 1, "eval_max_episode_steps": 10, "log_interval": 256,
            "checkpoint_interval": 10 * steps, "progress": False}
    with tempfile.TemporaryDirectory() as tmp:
        out = local_and_ray(LocalRuntime, base, Path(tmp), 1500)
        RayRuntime(RunConfig.from_flat({**base, "runtime": "ray", "num_workers": 2, "samples_per_insert": 0,
                                        "total_steps": 25 * steps}), Path(tmp) / "ray_nolimit").run()
        out["ray_no_limiter"] = window_rates(Path(tmp) / "ray_nolimit", 1500)
    from afterstate_rl.envs import make_vector

    env = make_vector("HalfCheetah-v5", 16, 0)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (200, 16, 6)).astype(np.float32)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    out["raw_env_steps_per_s"] = 200 * 16 / (time.perf_counter() - start)
    return out


def paint_rates(steps: int) -> dict:
    import yaml

    from afterstate_rl.distributed.config import flatten_yaml
    from afterstate_rl.distributed.paint_runtime import PaintRuntime

    preset = "configs/paint-synthetic.yaml"
    base = {**flatten_yaml(yaml.safe_load(Path(preset).read_text()), preset), "total_steps": steps, "warmup_steps": 1000,
            "eval_interval": 10 * steps, "eval_episodes": 2, "log_interval": 128, "checkpoint_interval": 10 * steps,
            "progress": False}
    with tempfile.TemporaryDirectory() as tmp:
        return local_and_ray(PaintRuntime, base, Path(tmp), 1200)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--json")
    parser.add_argument("--paint", action="store_true", help="only the PaintGym runtimes (3.)")
    args = parser.parse_args()
    ray.init(num_cpus=2, include_dashboard=False)
    if args.paint:
        import torch

        torch.set_num_threads(1)
        results = {"date": time.strftime("%Y-%m-%d"), "paint": paint_rates(args.steps)}
        ray.shutdown()
        local, remote = results["paint"]["local"], results["paint"]["ray"]
        for name, r in (("local", local), ("ray", remote)):
            print(f"PaintGym {name}: {r['env_steps_per_s']:.0f} env steps/s, {r['updates_per_s']:.2f} policy updates/s")
        print(f"ray / local: env steps {remote['env_steps_per_s'] / local['env_steps_per_s']:.2f}x, "
              f"updates {remote['updates_per_s'] / local['updates_per_s']:.2f}x")
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=2))
        return
    results = {"date": time.strftime("%Y-%m-%d"), "replay": {k: replay_rates(k) for k in SHAPES}}
    results["runtimes"] = runtime_rates(args.steps)
    ray.shutdown()
    for name, r in results["replay"].items():
        print(f"replay {name}: insert ray {r['ray_insert']:,.0f}/s vs in-process {r['local_insert']:,.0f}/s; "
              f"sample ray {r['ray_sample']:,.0f}/s vs in-process {r['local_sample']:,.0f}/s")
    rt = results["runtimes"]
    print(f"local: {rt['local']['env_steps_per_s']:.0f} env steps/s, {rt['local']['updates_per_s']:.1f} policy updates/s")
    print(f"ray (limiter 1 update/step): {rt['ray']['env_steps_per_s']:.0f} env steps/s, {rt['ray']['updates_per_s']:.1f} policy updates/s "
          f"({rt['ray']['updates_per_s'] / rt['local']['updates_per_s']:.2f}x local)")
    print(f"ray, limiter off: {rt['ray_no_limiter']['env_steps_per_s']:.0f} env steps/s "
          f"({rt['ray_no_limiter']['env_steps_per_s'] / rt['raw_env_steps_per_s']:.2f}x raw vector env {rt['raw_env_steps_per_s']:.0f})")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
