"""Where one PaintGym AS-DDPG update's time goes: one thread, 64×64, batch 32, configs/paint-synthetic.yaml.

Fills a canvas replay with random strokes, then times (median of --repeats interleaved rounds of
--n calls, after warm-up; the figures of 2026-12-16 took the best round) the whole `Agent.update`, the model update (cVAE ELBO step), the policy update (critic +
actor + targets) and their parts, on the same batch. `--set` changes preset keys (e.g.
model_maps=full, the first decoder), so variants are measured in one process, side by side.
Under `fp32_precision` (e.g. autocast-bf16) only the whole, model and policy updates run at that
precision: the finer parts call the learner's pieces directly, in float32.

Beside the times, the floating-point work of one whole update (torch.utils.flop_counter: the
convolutions, their backward passes and the matmuls) and the rate of a 2048×2048 float32 matmul
on the same thread (`benchmarks.harness.sgemm_gflops`): the update's work divided by that rate is what the update would take if
every operator ran at this core's matmul speed, a floor no exact float32 change can beat.

    python -m benchmarks.paint.update --json benchmarks/results/paint_update.json
    python -m benchmarks.paint.update --set model_maps=full
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import yaml

from benchmarks.harness import (
    finish,
    interleaved_medians,
    parse,
    parser,
    rate_of,
    sgemm_gflops,
)

PRESET = "configs/paint-synthetic.yaml"


def timings(overrides: dict[str, str], n: int, repeats: int, steps: int = 40) -> dict[str, float]:
    from afterstate_rl.replay import make_replay
    from afterstate_rl.run import RunConfig
    from afterstate_rl.run.config import flatten_yaml
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners import build, losses

    flat = flatten_yaml(yaml.safe_load(Path(PRESET).read_text()), PRESET)
    flat.update(overrides)
    config = RunConfig.from_flat(flat)
    kind = task_kind(config.task)
    chunk = kind.collector(kind.make_vector(16, 0), 0).collect(None, steps)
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
    rates = interleaved_medians({name: rate_of(fn) for name, fn in parts.items()}, n, repeats, warmup=1)
    result.update({name: 1.0 / r["median"] for name, r in rates.items()})  # seconds per call
    return result


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", action="append")
    p.add_argument("--n", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    args = parse(p, argv, __spec__.name)
    from afterstate_rl.learners import configure_torch

    configure_torch(1)
    groups = args.set or [[]]
    steps, sgemm = 40, (2048, 10)
    if args.tiny:  # 32×32 canvases, one call of each part
        args.n, args.repeats, steps, sgemm = 1, 1, 4, (256, 10)
        groups = [["canvas_size=32", "num_envs=4", *group] for group in groups]
    variants = [dict(item.split("=", 1) for item in group) for group in groups]
    results = {"threads": 1, "tiny": args.tiny, "sgemm_side": sgemm[0], "sgemm_gflops": sgemm_gflops(*sgemm), "variants": []}
    print(f"float32 matmul {sgemm[0]}x{sgemm[0]} on this thread: {results['sgemm_gflops']:.0f} GFLOP/s")
    for overrides in variants:
        parts = timings(overrides, args.n, args.repeats, steps)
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
    return finish(args, results)


if __name__ == "__main__":
    main()
