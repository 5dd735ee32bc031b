"""torch.compile of a whole update against eager, one torch thread, HalfCheetah shapes, batch 256.

The compiled contender wraps `PolicyLearner.update` and `ModelLearner.update` (everything an
update does after sampling) in torch.compile. The Adam steps stay eager: dynamo cannot trace
`FusedAdam`'s direct call of the fused kernel. Both contenders run the same replay, and their rounds
interleave (`benchmarks.harness.interleaved_medians`), as the throughput benchmark's do. (The
2026-12-17 figure compiled the policy learner's private `_update`, the same update without the
`fp32_precision` context around it.)

    python -m benchmarks.speed.compile_update [--algo as-sac] [--updates 200] [--rounds 3] [--mode default] \
        [--json benchmarks/results/compile_update.json]
"""

from __future__ import annotations

import time

import numpy as np
import torch
from afterstate_rl.learners import configure_torch

from benchmarks.harness import finish, interleaved_medians, parse, parser, rate_of
from benchmarks.speed.throughput import BATCH, agent_and_replay, random_transitions


def contender(algo: str, data: dict, compiled: bool, mode: str, warmup: int = 30):
    agent, replay = agent_and_replay(algo, data)
    if compiled:
        kw = {} if mode == "default" else {"mode": mode}
        learner, model_learner = agent.policy_learner, agent.model_learner
        optimizers = [*learner.optimizers().values(), *([model_learner.opt] if model_learner is not None else [])]
        for opt in optimizers:  # eager inside the compiled code: dynamo cannot trace FusedAdam's direct kernel call
            opt.step = torch._dynamo.disable(opt.step)
        learner.update = torch.compile(learner.update, **kw)
        if model_learner is not None:
            model_learner.update = torch.compile(model_learner.update, **kw)
    rng = np.random.default_rng(0)
    run = rate_of(lambda: agent.update(replay.sample(BATCH, rng)))
    start = time.perf_counter()
    run(warmup)  # compiles here
    return run, time.perf_counter() - start


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__, json_default="benchmarks/results/compile_update.json")
    p.add_argument("--algo", default="as-sac")
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--mode", default="default", help="torch.compile mode")
    args = parse(p, argv, __spec__.name)
    warmup = 30
    if args.tiny:
        args.updates, args.rounds, warmup = 2, 1, 2
    configure_torch(1)
    data = random_transitions(600 if args.tiny else 20_000, envs=2 if args.tiny else 16)
    eager, _ = contender(args.algo, data, False, args.mode, warmup)
    compiled, warmup_s = contender(args.algo, data, True, args.mode, warmup)
    rates = interleaved_medians({"eager": eager, "compiled": compiled}, args.updates, args.rounds)
    ratio = rates["compiled"]["median"] / rates["eager"]["median"]
    print(f"{args.algo}: eager {rates['eager']['median']:.1f} updates/s, compiled ({args.mode}) {rates['compiled']['median']:.1f} "
          f"({ratio:.2f}x), first {warmup} compiled updates {warmup_s:.1f} s")
    return finish(args, {"algo": args.algo, "mode": args.mode, "updates": args.updates, "rounds": args.rounds, "tiny": args.tiny,
                         "rates": rates, "compiled_over_eager": ratio, "first_compiled_updates": warmup,
                         "first_compiled_updates_s": warmup_s})


if __name__ == "__main__":
    main()
