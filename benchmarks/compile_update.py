"""torch.compile of a whole update against eager, one torch thread, HalfCheetah shapes, batch 256.

The compiled contender wraps `PolicyLearner._update` and `ModelLearner.update` (everything an
update does after sampling) in torch.compile. The Adam steps stay eager: dynamo cannot trace
`FusedAdam`'s direct call of the fused kernel. Both contenders run the same replay, and their rounds
interleave (`throughput.interleaved_medians`), as throughput.py's do.

    python benchmarks/compile_update.py [--algo as-sac] [--updates 200] [--rounds 3] [--mode default] \
        [--out benchmarks/results/compile_update.json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time

import numpy as np
import torch
from throughput import BATCH, agent_and_replay, interleaved_medians, random_transitions

from afterstate_rl.learners.optim import configure_torch


def contender(algo: str, data: dict, compiled: bool, mode: str):
    agent, replay = agent_and_replay(algo, data)
    if compiled:
        kw = {} if mode == "default" else {"mode": mode}
        learner, model_learner = agent.policy_learner, agent.model_learner
        optimizers = [*learner.optimizers().values(), *([model_learner.opt] if model_learner is not None else [])]
        for opt in optimizers:  # eager inside the compiled code: dynamo cannot trace FusedAdam's direct kernel call
            opt.step = torch._dynamo.disable(opt.step)
        learner._update = torch.compile(learner._update, **kw)
        if model_learner is not None:
            model_learner.update = torch.compile(model_learner.update, **kw)
    rng = np.random.default_rng(0)

    def run(n: int) -> float:
        start = time.perf_counter()
        for _ in range(n):
            agent.update(replay.sample(BATCH, rng))
        return n / (time.perf_counter() - start)

    start = time.perf_counter()
    run(30)  # compiles here
    return run, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="as-sac")
    parser.add_argument("--updates", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--mode", default="default", help="torch.compile mode")
    parser.add_argument("--out", default="benchmarks/results/compile_update.json", help="the result file")
    args = parser.parse_args()
    configure_torch(1)
    data = random_transitions(20_000)
    eager, _ = contender(args.algo, data, False, args.mode)
    compiled, warmup_s = contender(args.algo, data, True, args.mode)
    rates = interleaved_medians({"eager": eager, "compiled": compiled}, args.updates, args.rounds)
    ratio = rates["compiled"]["median"] / rates["eager"]["median"]
    print(f"{args.algo}: eager {rates['eager']['median']:.1f} updates/s, compiled ({args.mode}) {rates['compiled']['median']:.1f} "
          f"({ratio:.2f}x), first 30 compiled updates {warmup_s:.1f} s")
    result = {"date": datetime.date.today().isoformat(), "command": " ".join(["python", *sys.argv]), "torch": torch.__version__,
              "cpu_affinity": sorted(os.sched_getaffinity(0)), "algo": args.algo, "mode": args.mode, "updates": args.updates,
              "rounds": args.rounds, "rates": rates, "compiled_over_eager": ratio, "first_30_compiled_updates_s": warmup_s}
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
