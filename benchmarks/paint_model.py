"""The PaintGym world model (cVAE) on its own: update time and next-canvas error, by decoder.

Collects transitions of random strokes from PaintGym (64×64, the synthetic targets, 16 envs),
keeps the last 512 as a held-out set, trains each decoder variant for the same number of ELBO
updates at batch 32 on one thread, and reports seconds per update and per imagination
(decoder forward, batch 32), and the held-out next-canvas mean squared error of the
deterministic prediction (z = 0) — the model quality a faster decoder must not give up.

    python benchmarks/paint_model.py --updates 600 --json benchmarks/results/paint_model.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from afterstate_rl.distributed import RunConfig, make_replay
from afterstate_rl.envs import task_kind
from afterstate_rl.learners import configure_torch
from afterstate_rl.learners.model_learner import ModelLearner
from afterstate_rl.learners.paint_model import PaintWorldModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=600)
    parser.add_argument("--steps", type=int, default=250, help="vector steps of random strokes to collect (16 envs each)")
    parser.add_argument("--variants", nargs="+", default=["full", "stroke"], choices=["full", "stroke"])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    configure_torch(1)
    config = RunConfig.from_flat({"env": "afterstate_rl/PaintGym-v0", "algo": "as-ddpg", "canvas_size": 64, "num_envs": 16,
                                  "max_episode_steps": 50, "batch_size": 32, "buffer_size": 10_000, "action_penalty": 0.01})
    kind = task_kind(config.task)
    chunk = kind.collector(kind.make_vector(16, 0), 0).collect(None, args.steps)
    n = len(chunk)
    held = 512
    train = make_replay(kind.storage(16), n)
    train.add(type(chunk)({k: v[: n - held] for k, v in chunk.rows.items()}, chunk.lanes, chunk.source))
    test = make_replay(kind.storage(16), held)
    test.add(type(chunk)({k: v[n - held:] for k, v in chunk.rows.items()}, chunk.lanes, chunk.source))
    held_batch = test.sample(held, np.random.default_rng(1)).to("cpu")
    results = {"date": time.strftime("%Y-%m-%d"), "transitions": n, "held_out": held, "updates": args.updates, "variants": {}}
    for maps_at in args.variants:
        torch.manual_seed(0)
        model = PaintWorldModel(kind.obs_shape, kind.act_dim, config.task.max_episode_steps, maps_at=maps_at)
        learner = ModelLearner(model, config.algo.model_lr, "cpu")
        rng = np.random.default_rng(0)
        batches = [train.sample(32, rng).to("cpu") for _ in range(args.updates)]
        start = time.perf_counter()
        for batch in batches:
            learner.update(batch)
        per_update = (time.perf_counter() - start) / args.updates
        with torch.no_grad():
            predicted = model.next_obs(held_batch.obs, held_batch.action)[:, :3]
            mse = float((predicted - held_batch.next_obs[:, :3]).pow(2).mean())
            unchanged = float((held_batch.obs[:, :3] - held_batch.next_obs[:, :3]).pow(2).mean())
            obs32, act32 = held_batch.obs[:32], held_batch.action[:32]
            start = time.perf_counter()
            for _ in range(20):
                model.next_obs(obs32, act32)
            imagine = (time.perf_counter() - start) / 20
        row = {"update_s": per_update, "imagine_s": imagine, "held_out_canvas_mse": mse, "mse_of_predicting_no_change": unchanged}
        results["variants"][maps_at] = row
        print(f"decoder {maps_at}: {per_update:.3f} s/update, {imagine:.4f} s/imagination (batch 32), "
              f"held-out next-canvas MSE {mse:.5f} (predicting no change: {unchanged:.5f})", flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
