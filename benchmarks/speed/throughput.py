"""Gradient updates/s and collector env steps/s, one torch thread.

Updates: this project's SAC, TD3, DDPG and their AS forms (model update included; "as-sac" is
the paper's "Ours", without reward in the actor, "as-sac-ar" the AR form; "+bf16" marks
fp32_precision bf16, oneDNN's bfloat16 matmuls), against
Stable-Baselines3's SAC, all with batch 256 and [256, 256] networks, on replay filled with the
same random-policy HalfCheetah-v5 transitions. Every contender runs --updates updates per round,
the rounds interleave them (--rounds), and the median round counts: on a shared 2-core machine
speed drifts by 10-30% within minutes, and interleaving puts that drift on every contender
alike. Reports the fraction of the compute limit: the FLOPs of one SAC update (counted from the
layer shapes) at the single-thread sgemm rate measured here.

Collector: LocalRuntime.collect(1) (policy forward + vector-env step + replay insert) against the
raw Gymnasium vector env of the same task stepped with precomputed random actions, in
interleaved blocks, on HalfCheetah-v5, Hopper-v5 and Pendulum-v1.

    python -m benchmarks.speed.throughput [--updates 300] [--rounds 3] [--envs 16] [--json out.json]
    python -m benchmarks.speed.throughput --device cuda --algos sac as-sac   # a GPU's updates/s (eager), SB3 on it too
    python -m benchmarks.speed.throughput --tiny --json /tmp/t.json       # the smoke test's seconds
"""

from __future__ import annotations

import time

import numpy as np
import torch
from afterstate_rl.run import LocalRuntime, RunConfig
from afterstate_rl.replay.buffer import ReplayBuffer, transition_fields
from afterstate_rl.envs import Chunk, make_vector, real_next_obs
from afterstate_rl.learners import AlgoConfig, build, configure_torch
from afterstate_rl.learners.algorithms import variant_table

from benchmarks.harness import (
    finish,
    interleaved_medians,
    parse,
    parser,
    rate_of,
    sgemm_gflops,
)

TASK = "HalfCheetah-v5"
BATCH = 256
HIDDEN = (256, 256)
CONTENDERS = ("sac", "td3", "ddpg", "as-sac", "as-sac-ar", "as-td3", "as-ddpg", "sac+bf16", "as-sac+bf16", "td3+bf16")
COLLECTOR_TASKS = ("HalfCheetah-v5", "Hopper-v5", "Pendulum-v1")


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


def agent_and_replay(algo: str, data: dict, device: str = "cpu"):
    """This project's agent for `algo` (an algorithm or a named variant of `afterstate sweep`,
    e.g. as-sac-ar; a "+bf16" suffix sets fp32_precision bf16) at the benchmark's shapes, and a
    replay holding `data`."""
    obs_dim, act_dim = data["obs"].shape[1], data["action"].shape[1]
    name, _, precision = algo.partition("+")  # "sac+bf16": fp32_precision bf16
    agent = build(AlgoConfig(**variant_table().get(name, {"algo": name}), batch_size=BATCH, hidden_sizes=HIDDEN, fp32_precision=precision or "ieee"),
                  obs_dim, act_dim, TASK, device)
    replay = ReplayBuffer(len(data["obs"]), transition_fields(obs_dim, act_dim))
    replay.add(Chunk(data, lanes=1))
    return agent, replay


def ours_round(algo: str, data: dict, device: str = "cpu"):
    """A callable running `n` updates of `algo` and returning updates/s; agent and replay persist.
    On a GPU each round ends with a synchronisation, so the rate counts finished updates."""
    agent, replay = agent_and_replay(algo, data, device)
    sync = torch.cuda.synchronize if device.startswith("cuda") else None
    rng = np.random.default_rng(0)
    # exactly what the local runtime does per update: sample, then Agent.update
    return rate_of(lambda: agent.update(replay.sample(BATCH, rng).to(device)), sync=sync)


def sb3_round(data: dict, device: str = "cpu"):
    """The same for Stable-Baselines3 SAC; None where it is not installed."""
    try:
        import gymnasium as gym
        from stable_baselines3 import SAC
        from stable_baselines3.common.logger import configure
    except ImportError:
        return None
    env = gym.make(TASK)
    model = SAC("MlpPolicy", env, batch_size=BATCH, learning_starts=0, buffer_size=len(data["obs"]),
                policy_kwargs={"net_arch": list(HIDDEN)}, device=device, seed=0)
    model.set_logger(configure(None, []))
    n = len(data["obs"])
    for j in range(n):  # SB3's buffer takes (n_envs=1, ...) per add
        model.replay_buffer.add(data["obs"][j:j + 1], data["next_obs"][j:j + 1], data["action"][j:j + 1],
                                data["reward"][j:j + 1], data["terminated"][j:j + 1], [{}])

    def run(updates: int) -> float:  # one call of train() for all n updates, as SB3 runs them
        start = time.perf_counter()
        model.train(gradient_steps=updates, batch_size=BATCH)
        return updates / (time.perf_counter() - start)

    return run


def sac_update_gflop(obs_dim: int, act_dim: int) -> float:
    """Multiply-adds ×2 of one SAC update: target (actor + twin target critic forward), critic
    forward + backward (input and weight grads), actor forward, critic forward + input-grad
    backward, actor backward (input and weight grads)."""
    def mlp_flops(sizes: list[int]) -> float:
        return sum(2.0 * BATCH * a * b for a, b in zip(sizes[:-1], sizes[1:]))

    actor = mlp_flops([obs_dim, *HIDDEN, 2 * act_dim])
    critic = 2 * mlp_flops([obs_dim + act_dim, *HIDDEN, 1])
    return (actor + critic + 3 * critic + actor + 2 * critic + 2 * actor) / 1e9


def collector_rates(task: str, num_envs: int, steps: int, rounds: int) -> dict:
    """Env steps/s of the raw vector env (random actions) and of LocalRuntime.collect(1) on
    `task`, acting with the policy and, on the warm-up path, with random actions (which separates
    the policy's forward from the collector's own work, and resets as often as raw does), in
    interleaved blocks of `steps` vector steps."""
    env = make_vector(task, num_envs, 0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, num_envs, env.single_action_space.shape[0])).astype(np.float32)

    steps_taken = iter(range(10**12))
    raw = rate_of(lambda: env.step(actions[next(steps_taken) % steps]), units=num_envs)

    import tempfile

    def runtime(tmp: str, random_actions: bool) -> LocalRuntime:
        warmup = {"warmup_steps": 10**9, "total_steps": 10**9 + 1} if random_actions else {"warmup_steps": 0}
        config = RunConfig.from_flat({"env": task, "num_envs": num_envs, **warmup, "progress": False,
                                      "buffer_size": max(BATCH, (rounds + 1) * steps * num_envs) + 1, "hidden_sizes": list(HIDDEN)})
        return LocalRuntime(config, tmp)

    def collecting(rt: LocalRuntime):
        return rate_of(lambda: rt.collect(1), units=num_envs)  # one vector step into replay, as the local loop does

    with tempfile.TemporaryDirectory() as policy_dir, tempfile.TemporaryDirectory() as random_dir:
        runs = {"raw": raw, "ours": collecting(runtime(policy_dir, False)), "ours_random_actions": collecting(runtime(random_dir, True))}
        rates = interleaved_medians(runs, steps, rounds, warmup=min(20, steps))
    raw_rate = rates["raw"]["median"]
    return {"raw_env_steps_per_s": raw_rate, "collector_env_steps_per_s": rates["ours"]["median"],
            "ratio": rates["ours"]["median"] / raw_rate,
            "random_actions_env_steps_per_s": rates["ours_random_actions"]["median"],
            "random_actions_ratio": rates["ours_random_actions"]["median"] / raw_rate,
            "rounds": {k: v["rounds"] for k, v in rates.items()}}


# --tiny: seconds, for the smoke test; no figure comes from it.
TINY = {"updates": 4, "rounds": 1, "algos": ["sac", "as-sac"], "envs": 2, "env_steps": 5, "transitions": 600,
        "collector_tasks": ["Pendulum-v1"], "sgemm_calls": 20}


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("--updates", type=int, default=300, help="updates per contender per round")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--algos", nargs="*", default=list(CONTENDERS), help="update contenders (none: the collector only)")
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--env-steps", type=int, default=300, help="vector steps per collector block")
    p.add_argument("--device", default="cpu", help="where the learners run (cuda: updates only, no collector)")
    args = parse(p, argv, __spec__.name)
    size = {"transitions": 20_000, "collector_tasks": list(COLLECTOR_TASKS), "sgemm_calls": 2000}
    if args.tiny:
        size.update(TINY)
        args.updates, args.rounds, args.algos, args.envs, args.env_steps = (TINY[k] for k in ("updates", "rounds", "algos", "envs", "env_steps"))
    configure_torch(1)  # what every runtime process does: one thread, denormals flushed
    data = random_transitions(size["transitions"], envs=2 if args.tiny else 16)
    results: dict = {"threads": 1, "batch": BATCH, "hidden": list(HIDDEN), "rounds": args.rounds, "updates_per_round": args.updates,
                     "device": args.device, "tiny": args.tiny}
    runs = {}
    sb3 = sb3_round(data, args.device) if args.algos else None
    if sb3 is not None:
        runs["sb3_sac"] = sb3
    for algo in args.algos:
        runs[algo] = ours_round(algo, data, args.device)
    results["updates_per_s"] = interleaved_medians(runs, args.updates, args.rounds, warmup=min(20, args.updates)) if runs else {}
    results["sgemm_gflops"] = sgemm_gflops(256, size["sgemm_calls"])
    flop = sac_update_gflop(data["obs"].shape[1], data["action"].shape[1])
    results["sac_update_gflop"] = flop
    results["sac_compute_limit"] = results["sgemm_gflops"] / flop
    on_cpu = args.device == "cpu"
    results["collector"] = {task: collector_rates(task, args.envs, args.env_steps, args.rounds) for task in size["collector_tasks"]} if on_cpu else {}

    rates = {k: v["median"] for k, v in results["updates_per_s"].items()}
    sb3_rate = rates.get("sb3_sac")
    if rates:
        print(f"updates/s (batch {BATCH}, {list(HIDDEN)}, 1 thread, {TASK}, {args.device}; median of {args.rounds} interleaved rounds):")
    for name, rate in rates.items():
        ratio = f"  {rate / sb3_rate:.2f}x SB3 SAC" if sb3_rate else ""
        print(f"  {name:10s} {rate:7.1f}{ratio}")
    if "sac" in rates and on_cpu:
        print(f"compute limit: {flop:.3f} GFLOP per SAC update at {results['sgemm_gflops']:.0f} GFLOP/s sgemm = "
              f"{results['sac_compute_limit']:.0f} updates/s; our SAC reaches {rates['sac'] / results['sac_compute_limit']:.0%}")
    for task, c in results["collector"].items():
        print(f"collector {task}, {args.envs} envs: raw vector env {c['raw_env_steps_per_s']:.0f} env steps/s, ours "
              f"{c['collector_env_steps_per_s']:.0f} ({c['ratio']:.2f}x); ours with random actions "
              f"{c['random_actions_env_steps_per_s']:.0f} ({c['random_actions_ratio']:.2f}x)")
    return finish(args, results)


if __name__ == "__main__":
    main()
