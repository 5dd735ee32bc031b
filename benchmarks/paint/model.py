"""The PaintGym world model (cVAE) on its own: update time and next-canvas error, by decoder and loss.

Collects transitions of random strokes from PaintGym (64×64, the synthetic targets, 16 envs),
keeps the last 512 as a held-out set, trains each decoder (`--variants`) with each loss
(`--objectives`: the hybrid objective or the ELBO alone) for the same number of updates at
batch 32 on one thread, and reports seconds per update and per imagination (decoder forward,
batch 32), and, at each quarter of the updates, on the held-out set:
  - the next-canvas mean squared error of the deterministic prediction (z = 0; D.3's cVAE, `mlp`,
    decodes its posterior mean), what imagination uses: the model quality a faster decoder must
    not give up;
  - the same error decoding the posterior mean (z from q, which sees the next canvas; for `mlp`
    the prediction itself);
  - the posterior's KL to the prior, in nats: how much of the stroke z carries.

    python -m benchmarks.paint.model --updates 2400 --json benchmarks/results/paint_model_objectives.json
    python -m benchmarks.paint.model --variants full stroke --objectives elbo --updates 600
    python -m benchmarks.paint.model --variants mlp stroke --updates 1200   # D.3's cVAE beside the stroke decoder
"""

from __future__ import annotations

import numpy as np
import torch
from afterstate_rl.replay import make_replay
from afterstate_rl.run import RunConfig
from afterstate_rl.envs import task_kind
from afterstate_rl.learners import configure_torch
from afterstate_rl.learners.model_learner import ModelLearner
from afterstate_rl.learners.optim import evaluating
from afterstate_rl.learners.paint_model import MAPS, OBJECTIVES, PaintWorldModel, PaperPaintWorldModel

from benchmarks.harness import finish, parse, parser, rate_of


@torch.no_grad()
def held_out_errors(model: PaintWorldModel, held) -> dict[str, float]:
    """Next-canvas MSE of the prediction and at the posterior mean, and the posterior's KL (nats
    per transition). D.3's cVAE predicts from its posterior mean (its q sees C and a only), so
    its two errors are one; its BatchNorm uses the running statistics, as imagination does."""
    canvas, next_canvas = held.obs[:, :3], held.next_obs[:, :3]
    with evaluating(model):
        if isinstance(model, PaperPaintWorldModel):
            mean, log_var = model.posterior_params(canvas, held.action)
        else:
            mean, log_var = model.posterior_params(canvas, next_canvas, held.action)
        return {
            "canvas_mse": float((model.next_obs(held.obs, held.action)[:, :3] - next_canvas).pow(2).mean()),
            "posterior_mean_mse": float((model.decode(mean, canvas, held.action) - next_canvas).pow(2).mean()),
            "kl_nats": float(model.kl_to_prior(mean, log_var)),
        }


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("--updates", type=int, default=600)
    p.add_argument("--steps", type=int, default=250, help="vector steps of random strokes to collect (16 envs each)")
    p.add_argument("--variants", nargs="+", default=["stroke"], choices=[*MAPS, "mlp"], help="decoders; mlp: D.3's cVAE (PaperPaintWorldModel)")
    p.add_argument("--objectives", nargs="+", default=["elbo", "hybrid"], choices=list(OBJECTIVES))
    args = parse(p, argv, __spec__.name)
    canvas, held = 64, 512
    if args.tiny:  # 32×32, 4 updates, 64 held out
        canvas, held, args.updates, args.steps = 32, 64, 4, 8
    configure_torch(1)
    config = RunConfig.from_flat({"env": "afterstate_rl/PaintGym-v0", "algo": "as-ddpg", "canvas_size": canvas, "num_envs": 16,
                                  "max_episode_steps": 50, "batch_size": 32, "buffer_size": 10_000, "action_penalty": 0.01})
    kind = task_kind(config.task)
    chunk = kind.collector(kind.make_vector(16, 0), 0).collect(None, args.steps)
    n = len(chunk)
    train = make_replay(kind.storage(16), n)
    train.add(type(chunk)({k: v[: n - held] for k, v in chunk.rows.items()}, chunk.lanes, chunk.source))
    test = make_replay(kind.storage(16), held)
    test.add(type(chunk)({k: v[n - held:] for k, v in chunk.rows.items()}, chunk.lanes, chunk.source))
    held_batch = test.sample(held, np.random.default_rng(1)).to("cpu")
    results = {"tiny": args.tiny, "canvas_size": canvas, "transitions": n, "held_out": held, "updates": args.updates, "variants": {}}
    unchanged = float((held_batch.obs[:, :3] - held_batch.next_obs[:, :3]).pow(2).mean())
    results["mse_of_predicting_no_change"] = unchanged
    for maps_at in args.variants:
        for objective in args.objectives:
            torch.manual_seed(0)
            if maps_at == "mlp":
                model = PaperPaintWorldModel(kind.obs_shape, kind.act_dim, config.task.max_episode_steps, objective=objective)
            else:
                model = PaintWorldModel(kind.obs_shape, kind.act_dim, config.task.max_episode_steps, maps_at=maps_at, objective=objective)
            learner = ModelLearner(model, config.algo.model_lr, "cpu")
            rng = np.random.default_rng(0)  # the same batches for every variant, sampled outside the timing
            curve, seconds = [], 0.0
            for quarter in range(4):
                for _ in range((quarter + 1) * args.updates // 4 - quarter * args.updates // 4):
                    batch = train.sample(32, rng).to("cpu")  # one at a time: 2,400 batches of 64×64 planes would be 18 GB
                    seconds += 1.0 / rate_of(lambda batch=batch: learner.update(batch))(1)
                curve.append({"updates": learner.updates, **held_out_errors(model, held_batch)})
            with torch.no_grad():
                obs32, act32 = held_batch.obs[:32], held_batch.action[:32]
                imagine = 1.0 / rate_of(lambda: model.next_obs(obs32, act32))(20)  # seconds per imagination
            final = curve[-1]
            row = {"update_s": seconds / args.updates, "imagine_s": imagine, "held_out_canvas_mse": final["canvas_mse"],
                   "mse_of_predicting_no_change": unchanged, "curve": curve}
            results["variants"][f"{maps_at}/{objective}"] = row
            print(f"decoder {maps_at}, loss {objective}: {row['update_s']:.3f} s/update, {imagine:.4f} s/imagination (batch 32), "
                  f"held-out next-canvas MSE {final['canvas_mse']:.5f} (posterior mean {final['posterior_mean_mse']:.5f}, "
                  f"KL {final['kl_nats']:.1f} nats; predicting no change: {unchanged:.5f})", flush=True)
            for point in curve:
                print(f"  {point['updates']:6d} updates: z = 0 {point['canvas_mse']:.5f}, posterior mean {point['posterior_mean_mse']:.5f}, "
                      f"KL {point['kl_nats']:.1f}", flush=True)
    return finish(args, results)


if __name__ == "__main__":
    main()
