"""Where one PaintGym AS-DDPG update's time goes: one thread, 64×64, batch 32, configs/paint-synthetic.yaml.

Fills a canvas replay with random strokes, then times (best of --repeats rounds of --n calls, after
warm-up) the whole `Agent.update`, the model update (cVAE ELBO step), the policy update (critic +
actor + targets) and their parts, on the same batch. `--set` changes preset keys (e.g.
model_maps=full, the first decoder), so variants are measured in one process, side by side.
Under `fp32_precision` (e.g. autocast-bf16) only the whole, model and policy updates run at that
precision: the finer parts call the learner's pieces directly, in float32.

Beside the times, the floating-point work of one whole update (torch.utils.flop_counter: the
convolutions, their backward passes and the matmuls) and the rate of a 2048×2048 float32 matmul
on the same thread: the update's work divided by that rate is what the update would take if
every operator ran at this core's matmul speed, a floor no exact float32 change can beat.

    python benchmarks/paint_update.py --json benchmarks/results/paint_update.json
    python benchmarks/paint_update.py --set model_maps=full
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import yaml

PRESET = "configs/paint-synthetic.yaml"


def timings(overrides: dict[str, str], n: int, repeats: int) -> dict[str, float]:
    from afterstate_rl.distributed import RunConfig, make_replay
    from afterstate_rl.distributed.config import flatten_yaml
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners import build, losses

    flat = flatten_yaml(yaml.safe_load(Path(PRESET).read_text()), PRESET)
    flat.update(overrides)
    config = RunConfig.from_flat(flat)
    kind = task_kind(config.task)
    chunk = kind.collector(kind.make_vector(16, 0), 0).collect(None, 40)
    replay = make_replay(kind.storage(16), len(chunk))
    replay.add(chunk)
    torch.manual_seed(0)
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    rng = np.random.default_rng(0)
    batch = replay.sample(config.algo.batch_size, rng).to("cpu")
    for _ in range(3):
        agent.update(batch)
    policy, model = agent.policy_learner, agent.model_learner

    def critic_step() -> None:
        loss = losses.critic_loss(policy.critic(*policy.value.real_input(batch)), policy.td_target(batch))
        policy.critic_opt.zero_grad(set_to_none=True)
        loss.backward()

    def actor_step() -> None:
        loss, _ = policy.actor_loss(batch.obs)
        policy.actor_opt.zero_grad(set_to_none=True)
        loss.backward()

    def no_grad(fn):
        def call() -> None:
            with torch.no_grad():
                fn()
        return call

    parts = {
        "whole update (model + policy)": lambda: agent.update(batch),
        "model update (cVAE step)": lambda: model.update(batch),
        "policy update (critic + actor + targets)": lambda: policy.update(batch),
        "critic step with its target (fwd + bwd)": critic_step,
        "of which the target (imagination + target critic)": no_grad(lambda: policy.td_target(batch)),
        "actor loss (imagination + critic, fwd + bwd)": actor_step,
        "one imagination (world model forward)": no_grad(lambda: policy.model.step(batch.obs, batch.action)),
        "critic forward": no_grad(lambda: policy.critic(*policy.value.real_input(batch))),
        "actor forward": no_grad(lambda: policy.actor(batch.obs)),
    }
    if model is None:
        parts = {k: v for k, v in parts.items() if not k.startswith("model")}
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        agent.update(batch)
    result = {"gflop per whole update": counter.get_total_flops() / 1e9}
    for name, fn in parts.items():
        fn()
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(n):
                fn()
            best = min(best, (time.perf_counter() - start) / n)
        result[name] = best
    return result


def sgemm_gflops(side: int = 2048, calls: int = 10) -> float:
    """GFLOP/s of a float32 side × side matmul, best of 3 rounds of `calls`."""
    a, b = torch.randn(side, side), torch.randn(side, side)
    a @ b
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(calls):
            a @ b
        best = min(best, (time.perf_counter() - start) / calls)
    return 2 * side**3 / best / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", action="append")
    parser.add_argument("--n", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    from afterstate_rl.learners import configure_torch

    configure_torch(1)
    variants = [dict(item.split("=", 1) for item in group) for group in (args.set or [[]])]
    results = {"date": time.strftime("%Y-%m-%d"), "threads": 1, "sgemm_gflops": sgemm_gflops(), "variants": []}
    print(f"float32 matmul 2048x2048 on this thread: {results['sgemm_gflops']:.0f} GFLOP/s")
    for overrides in variants:
        parts = timings(overrides, args.n, args.repeats)
        results["variants"].append({"overrides": overrides, "seconds": parts})
        print(f"overrides {overrides or 'none (the preset)'}")
        gflop = parts.pop("gflop per whole update")
        for name, seconds in parts.items():
            print(f"  {name:52s} {seconds:.4f} s")
        whole = parts["whole update (model + policy)"]
        floor = gflop / results["sgemm_gflops"]
        results["variants"][-1].update(gflop_per_update=gflop, achieved_gflops=gflop / whole, floor_s_at_sgemm_rate=floor)
        print(f"  work: {gflop:.2f} GFLOP per whole update, {gflop / whole:.0f} GFLOP/s achieved; "
              f"at the matmul rate it would take {floor:.3f} s")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
