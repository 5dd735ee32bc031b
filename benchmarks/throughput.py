"""Gradient updates/s and collector env steps/s on HalfCheetah-v5, one torch thread.

Compares, in one process and one run: this project's SAC, TD3 and AS-SAC (model update
included) against Stable-Baselines3's SAC, all with batch 256 and [256, 256] networks, on replay
filled with the same random-policy HalfCheetah transitions. Reports the fraction of the compute
limit: the FLOPs of one SAC update (counted from the layer shapes) at the single-thread sgemm
rate measured here. Then the collector (policy forward + vector-env step + replay insert) against
the raw Gymnasium vector env with random actions.

    python benchmarks/throughput.py [--updates 300] [--envs 16] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from afterstate_rl.distributed import LocalRuntime, RunConfig
from afterstate_rl.distributed.replay import ReplayBuffer, transition_fields
from afterstate_rl.envs import Chunk, make_vector, real_next_obs
from afterstate_rl.learners import AlgoConfig, build

TASK = "HalfCheetah-v5"
BATCH = 256
HIDDEN = (256, 256)


def random_transitions(n: int, seed: int = 0, task: str = TASK, envs: int = 16) -> dict[str, np.ndarray]:
    """n transitions of a uniform random policy on `envs` envs of `task` (same-step autoreset)."""
    env = make_vector(task, envs, seed)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out: dict[str, list] = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated")}
    while sum(len(o) for o in out["obs"]) < n:
        action = rng.uniform(-1, 1, (envs, env.single_action_space.shape[0])).astype(np.float32)
        next_obs, reward, terminated, truncated, info = env.step(action)
        for k, v in (("obs", obs), ("action", action), ("reward", reward),
                     ("next_obs", real_next_obs(next_obs, terminated, truncated, info)), ("terminated", terminated)):
            out[k].append(np.asarray(v, dtype=np.float32))
        obs = next_obs
    env.close()
    return {k: np.concatenate(v)[:n] for k, v in out.items()}


def agent_and_replay(algo: str, data: dict):
    """This project's agent for `algo` at the benchmark's shapes, and a replay holding `data`."""
    obs_dim, act_dim = data["obs"].shape[1], data["action"].shape[1]
    agent = build(AlgoConfig(algo=algo, batch_size=BATCH, hidden_sizes=HIDDEN), obs_dim, act_dim, TASK)
    replay = ReplayBuffer(len(data["obs"]), transition_fields(obs_dim, act_dim))
    replay.add(Chunk(data, lanes=1))
    return agent, replay


def ours_updates_per_s(algo: str, data: dict, updates: int) -> float:
    agent, replay = agent_and_replay(algo, data)
    rng = np.random.default_rng(0)

    def one() -> None:  # exactly what LocalRuntime._update does per update
        agent.update(replay.sample(BATCH, rng).to("cpu"))

    for _ in range(20):
        one()
    start = time.perf_counter()
    for _ in range(updates):
        one()
    return updates / (time.perf_counter() - start)


def sb3_updates_per_s(data: dict, updates: int) -> float | None:
    try:
        import gymnasium as gym
        from stable_baselines3 import SAC
        from stable_baselines3.common.logger import configure
    except ImportError:
        return None
    env = gym.make(TASK)
    model = SAC("MlpPolicy", env, batch_size=BATCH, learning_starts=0, buffer_size=len(data["obs"]),
                policy_kwargs={"net_arch": list(HIDDEN)}, device="cpu", seed=0)
    model.set_logger(configure(None, []))
    n = len(data["obs"])
    for i in range(0, n, 1000):  # SB3's buffer takes (n_envs=1, ...) per add
        for j in range(i, min(i + 1000, n)):
            model.replay_buffer.add(data["obs"][j:j + 1], data["next_obs"][j:j + 1], data["action"][j:j + 1],
                                    data["reward"][j:j + 1], data["terminated"][j:j + 1], [{}])
    model.train(gradient_steps=20, batch_size=BATCH)
    start = time.perf_counter()
    model.train(gradient_steps=updates, batch_size=BATCH)
    return updates / (time.perf_counter() - start)


def sgemm_gflops() -> float:
    a, b = torch.randn(256, 256), torch.randn(256, 256)
    for _ in range(50):
        a @ b
    reps = 2000
    start = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * 256**3 * reps / (time.perf_counter() - start) / 1e9


def sac_update_gflop(obs_dim: int, act_dim: int) -> float:
    """Multiply-adds ×2 of one SAC update: target (actor + twin target critic forward), critic
    forward + backward (input and weight grads), actor forward, critic forward + input-grad
    backward, actor backward (input and weight grads)."""
    def mlp_flops(sizes: list[int]) -> float:
        return sum(2.0 * BATCH * a * b for a, b in zip(sizes[:-1], sizes[1:]))

    actor = mlp_flops([obs_dim, *HIDDEN, 2 * act_dim])
    critic = 2 * mlp_flops([obs_dim + act_dim, *HIDDEN, 1])
    return (actor + critic + 3 * critic + actor + 2 * critic + 2 * actor) / 1e9


def collector_rates(num_envs: int, steps: int) -> tuple[float, float]:
    env = make_vector(TASK, num_envs, 0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, num_envs, env.single_action_space.shape[0])).astype(np.float32)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    raw = steps * num_envs / (time.perf_counter() - start)

    config = RunConfig.from_flat({"env": TASK, "num_envs": num_envs, "warmup_steps": 0, "progress": False,
                                  "buffer_size": steps * num_envs + 1, "hidden_sizes": list(HIDDEN)})
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        runtime = LocalRuntime(config, tmp)
        start = time.perf_counter()
        for _ in range(steps):
            runtime.collect(1)  # one vector step into replay, as the local loop does
        ours = steps * num_envs / (time.perf_counter() - start)
    return raw, ours


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--env-steps", type=int, default=300, help="vector steps for the collector comparison")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = random_transitions(20_000)
    results: dict = {"date": time.strftime("%Y-%m-%d"), "torch": torch.__version__, "cpu": platform.processor() or platform.machine(),
                     "threads": 1, "batch": BATCH, "hidden": list(HIDDEN)}
    results["sb3_sac"] = sb3_updates_per_s(data, args.updates)
    for algo in ("sac", "td3", "as-sac"):
        results[algo] = ours_updates_per_s(algo, data, args.updates)
    results["sgemm_gflops"] = sgemm_gflops()
    flop = sac_update_gflop(data["obs"].shape[1], data["action"].shape[1])
    results["sac_update_gflop"] = flop
    results["sac_compute_limit"] = results["sgemm_gflops"] / flop
    results["raw_env_steps_per_s"], results["collector_env_steps_per_s"] = collector_rates(args.envs, args.env_steps)

    sb3 = results["sb3_sac"]
    print(f"updates/s (batch {BATCH}, {list(HIDDEN)}, 1 thread, {TASK}):")
    if sb3:
        print(f"  Stable-Baselines3 SAC  {sb3:7.1f}")
    for algo in ("sac", "td3", "as-sac"):
        ratio = f"  {results[algo] / sb3:.2f}x SB3 SAC" if sb3 else ""
        print(f"  afterstate-rl {algo:7s} {results[algo]:7.1f}{ratio}")
    print(f"compute limit: {flop:.3f} GFLOP per SAC update at {results['sgemm_gflops']:.0f} GFLOP/s sgemm = "
          f"{results['sac_compute_limit']:.0f} updates/s; our SAC reaches {results['sac'] / results['sac_compute_limit']:.0%}")
    print(f"collector, {args.envs} envs: raw vector env {results['raw_env_steps_per_s']:.0f} env steps/s, ours "
          f"{results['collector_env_steps_per_s']:.0f} ({results['collector_env_steps_per_s'] / results['raw_env_steps_per_s']:.2f}x)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
