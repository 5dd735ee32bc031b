"""Where one update's time goes, per algorithm (HalfCheetah-v5 shapes, batch 256, [256, 256], one thread).

Each phase of `PolicyLearner.update` (and, for AS-SAC, the model learner's step) is timed on its
own over --updates updates, in the order the update runs them, on batches sampled from a replay
of random-policy transitions. The phases: sampling (replay → batch tensors), the critic target
(no-grad forward), the critic forward and loss, its backward, its optimizer step, the actor loss
(forward), its backward, its optimizer step, SAC's temperature step, the Polyak target update
and the model update. Beside them: the whole `Agent.update` timed in one loop, and the share of
its wall time that no aten operator accounts for in torch.profiler (Python and dispatch overhead).

    python -m benchmarks.speed.update_profile [--updates 300] [--json benchmarks/results/update_profile.json]
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np
from afterstate_rl.learners import configure_torch, losses
from afterstate_rl.learners.optim import polyak

from benchmarks.harness import finish, parse, parser, rate_of
from benchmarks.speed.throughput import (
    BATCH,
    HIDDEN,
    TASK,
    agent_and_replay,
    random_transitions,
)

ALGOS = ("sac", "td3", "ddpg", "as-sac", "as-sac-ar", "as-td3", "as-ddpg")


def profile(algo: str, data: dict, updates: int, profiled: int = 50) -> dict:
    agent, replay = agent_and_replay(algo, data)
    rng = np.random.default_rng(0)
    policy, model = agent.policy_learner, agent.model_learner
    for _ in range(20):
        agent.update(replay.sample(BATCH, rng).to("cpu"))

    whole = 1.0 / rate_of(lambda: agent.update(replay.sample(BATCH, rng).to("cpu")))(updates)

    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        start = time.perf_counter()
        for _ in range(profiled):
            agent.update(replay.sample(BATCH, rng).to("cpu"))
        profiled_wall = time.perf_counter() - start
    # Self CPU time of every aten operator: the time spent computing rather than in Python and dispatch.
    aten = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key.startswith("aten::")) / 1e6

    phases: dict[str, float] = defaultdict(float)

    @contextmanager
    def phase(name: str):
        t = time.perf_counter()
        yield
        phases[name] += time.perf_counter() - t

    rule = policy.rule
    for _ in range(updates):
        with phase("sampling"):
            batch = replay.sample(BATCH, rng).to("cpu")
        if model is not None:
            with phase("model update"):
                model.update(batch)
        with phase("critic target"):
            target = policy.td_target(batch)
        with phase("critic forward + loss"):
            critic_loss = losses.critic_loss(policy.critic(*policy.value.real_input(batch)), target)
        with phase("critic backward"):
            policy.critic_opt.zero_grad(set_to_none=True)
            critic_loss.backward()
        with phase("critic optimizer step"):
            policy.critic_opt.step()
        policy.updates += 1
        if policy.updates % rule.actor_every:
            continue
        with phase("actor loss (forward)"):
            actor_loss, log_prob = policy.actor_loss(batch.obs)
        with phase("actor backward"):
            policy.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
        with phase("actor optimizer step"):
            policy.actor_opt.step()
        with phase("temperature step" if policy.config.spec.stochastic_actor else "actor target Polyak"):
            rule.after_actor_step(log_prob, {})
        with phase("critic target Polyak"):
            polyak(policy.target_critic, policy.critic, policy.config.tau)
    per_update = {k: v / updates for k, v in phases.items()}
    return {"updates_per_s": 1.0 / whole, "whole_update_s": whole, "phases_s": per_update,
            "overhead_share": max(0.0, 1.0 - aten / profiled_wall)}


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    args = parse(p, argv, __spec__.name)
    if args.tiny:
        args.updates, args.algos = 3, ["sac", "as-sac"]
    configure_torch(1)
    data = random_transitions(600 if args.tiny else 20_000, envs=2 if args.tiny else 16)
    results = {"task": TASK, "batch": BATCH, "hidden": list(HIDDEN), "threads": 1, "tiny": args.tiny, "algos": {}}
    for algo in args.algos:
        r = profile(algo, data, args.updates, profiled=3 if args.tiny else 50)
        results["algos"][algo] = r
        total = sum(r["phases_s"].values())
        print(f"{algo}: {r['updates_per_s']:.1f} updates/s ({r['whole_update_s'] * 1e3:.2f} ms); "
              f"not in aten operators (Python, dispatch): {r['overhead_share']:.0%}")
        for name, seconds in r["phases_s"].items():
            print(f"  {name:34s} {seconds * 1e3:6.2f} ms  {seconds / total:5.1%}")
    return finish(args, results)


if __name__ == "__main__":
    main()
