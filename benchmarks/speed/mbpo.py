"""MBPO's throughput on Hopper-v5: the batched ensemble's model-rollout transitions/s, one model-fit
epoch, and policy updates/s of SAC (mbpo) and AS-SAC (mbpo-as) on the mixed batches.

In one process and one run, on replay filled with random-policy Hopper transitions:
  - rollout: `MBPOAgent.rollout` of R start states for k steps (policy sample + all 7 members
    in one batched forward per chunk + TS1 draw + termination fn + model-buffer insert), as
    transitions stored per second; beside it the ensemble's forward alone (transitions/s);
  - fit: seconds per epoch of `EnsembleLearner.fit` over N real rows (capped at `--fit-epochs`);
  - updates: policy updates/s (mixed 5% real / 95% model batch of 256, one update each).
Defaults are the original's sizes (7 members x 4 x 200, batch 256, [256, 256] SAC); the
measurement itself is short (seconds). Nothing here is a learning result.

    python -m benchmarks.speed.mbpo [--rows 20000] [--rollout 20000] [--k 5] [--updates 200] [--threads 1] [--device cpu] [--json out.json]
"""

from __future__ import annotations

import time

import numpy as np
import torch
from afterstate_rl.replay.buffer import ReplayBuffer, transition_fields
from afterstate_rl.envs import Chunk
from afterstate_rl.learners import AlgoConfig, Batch, MBPOAgent, build, configure_torch

from benchmarks.harness import finish, parse, rate_of
from benchmarks.harness import parser as harness_parser
from benchmarks.speed.throughput import random_transitions

TASK = "Hopper-v5"
ENVS = 8


def main(argv: list[str] | None = None) -> dict:
    parser = p = harness_parser(__doc__)
    parser.add_argument("--rows", type=int, default=20_000, help="real transitions in replay (the fit's data)")
    parser.add_argument("--rollout", type=int, default=20_000, help="start states per rollout (the original: 100000)")
    parser.add_argument("--k", type=int, default=5, help="rollout length")
    parser.add_argument("--fit-epochs", type=int, default=2)
    parser.add_argument("--updates", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    args = parse(p, argv, __spec__.name)
    if args.tiny:
        args.rows, args.rollout, args.k, args.fit_epochs, args.updates = 1_000, 200, 1, 1, 3
    configure_torch(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    data = random_transitions(args.rows, task=TASK, envs=2 if args.tiny else ENVS)
    obs_dim, act_dim = data["obs"].shape[1], data["action"].shape[1]
    replay = ReplayBuffer(args.rows, transition_fields(obs_dim, act_dim))
    replay.add(Chunk(data, lanes=1))
    result: dict = {"task": TASK, "device": str(device), "threads": args.threads, "tiny": args.tiny, "rows": args.rows, "rollout_batch": args.rollout, "k": args.k}
    for algo in ("mbpo", "mbpo-as"):
        config = AlgoConfig(algo=algo, rollout_batch_size=args.rollout, model_max_epochs=args.fit_epochs, rollout_schedule=(0, 1, args.k, args.k))
        agent = build(config, obs_dim, act_dim, TASK, device)
        assert isinstance(agent, MBPOAgent)
        start = time.perf_counter()
        fit = agent.after_collect(replay, env_step=args.rows)  # fit (capped) + one rollout of k steps
        sync()
        fit_and_roll = time.perf_counter() - start
        row: dict = {"fit_epochs": float(fit["model_epochs"]), "fit_plus_rollout_s": fit_and_roll}
        starts = torch.as_tensor(data["obs"][np.random.default_rng(1).integers(0, args.rows, args.rollout)], device=device)
        model = agent.model_learner
        stored = 0

        def roll() -> None:
            nonlocal stored
            rows, rolled = model.rollout(starts, args.k)
            model.model_buffer.add(**rows)
            sync()
            stored = int(rolled["rollout_transitions"])

        row["rollout_transitions_per_s"] = stored * rate_of(roll)(1)
        with torch.no_grad():
            actions = torch.rand(args.rollout, act_dim, device=device) * 2 - 1
            row["ensemble_sample_transitions_per_s"] = rate_of(lambda: model.ensemble.sample(starts, actions), args.rollout, sync)(3)
        real = Batch.from_mapping(replay.sample_rows(config.batch_size, np.random.default_rng(2)))
        agent.update(real)  # warm-up
        sync()
        row["policy_updates_per_s"] = rate_of(lambda: (agent.update(real), sync()))(args.updates)
        fit_start = time.perf_counter()
        fitted = model.fitter.fit(*(torch.as_tensor(data[k], device=device) for k in ("obs", "action", "reward", "next_obs")))
        sync()
        row["fit_s_per_epoch"] = (time.perf_counter() - fit_start) / fitted["model_epochs"]
        row["fit_train_rows"] = fitted["model_train_rows"]
        result[algo] = row
        print(f"{algo}: rollout {row['rollout_transitions_per_s']:.0f} transitions/s (ensemble sample alone "
              f"{row['ensemble_sample_transitions_per_s']:.0f}/s), policy {row['policy_updates_per_s']:.1f} updates/s, "
              f"fit {row['fit_s_per_epoch']:.2f} s/epoch on {int(row['fit_train_rows'])} rows")
    return finish(args, result)


if __name__ == "__main__":
    main()
