"""Where an afterstate actor's gradient comes from on PaintGym: the reward term against the value term.

AS-DDPG's actor ascends Q(s, a) = f_rew(s, a) + γ·V(s, f_trans(s, a)) (AR on, the paint presets).
With the L2 reward (L_t − L_{t+1}) / L_0, rewards telescope: an ideal V(s, s₁) is
(L(s₁) − E[L_T | s₁]) / L_0, so its gradient through the canvas cancels all but (1 − γ) of the
reward's and the actor learns only from how a stroke changes the final canvas. This script trains one
run of a PaintGym sweep grid (configs/sweeps/paint-synthetic.yaml, or with --small
paint-synthetic-small.yaml's cut: the keys `afterstate sweep` gives that trial, through LocalRuntime) and, every --every updates, measures on the
update's batch, per sample, the gradients with respect to the action of the reward term g_r = ∂f_rew/∂a
and of the value term g_v = ∂γV/∂a: their norms, cos(g_r, g_v), and cos(g_r, g_r + g_v) (does the
actor still follow the reward?). One JSON per run, with the run's evaluations.

    python -m benchmarks.paint.gradients --small --variant as-ddpg-gt --steps 4000 --out benchmarks/results/paint_gradients
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import torch

from afterstate_rl.sweep import load_grid, plan_sweep
from benchmarks.harness import finish, parse, parser

GRIDS = {False: Path("configs/sweeps/paint-synthetic.yaml"), True: Path("configs/sweeps/paint-synthetic-small.yaml")}
ALIASES = {"as-ddpg": "as-ddpg-ar", "as-ddpg-gt": "as-ddpg-ar-gt"}  # the names of the first commands: the preset's AR forms


def run_config(variant: str, seed: int, steps: int, small: bool, overrides: dict):
    """The RunConfig `afterstate sweep` gives this trial of the grid, with `overrides` set on top."""
    grid = load_grid(GRIDS[small])
    grid.algos, grid.seeds, grid.steps = [ALIASES.get(variant, variant)], [seed], steps
    grid.sets = {**grid.sets, "eval_interval": max(steps // (5 if small else 3), 1), "checkpoint_interval": steps, **overrides}
    (trial,) = plan_sweep(grid, Path(tempfile.mkdtemp()))
    return trial.config


def gradient_stats(learner, obs: torch.Tensor, spec) -> dict[str, float]:
    """Per-sample gradient statistics of the actor objective's two terms at a = μ(s), and the
    real (renderer's) reward of μ(s) beside the imagined one: how far the actor exploits the model."""
    from afterstate_rl.learners.optim import evaluating, frozen

    with frozen(learner.critic, learner.model), evaluating(learner.critic, learner.model, learner.actor):
        action = learner.actor(obs).detach().requires_grad_(True)
        x1, reward, _ = learner.value.imagine(obs, action)
        value = learner.config.gamma * learner.rule.ascended(learner.critic(*x1))
        g_r, = torch.autograd.grad(reward.sum(), action, retain_graph=True)
        g_v, = torch.autograd.grad(value.sum(), action)
    with torch.no_grad():
        real_next = spec.gt_dynamics(obs, action)
        real_reward = spec.gt_transition_reward(obs, real_next)
        bound = spec.gt_transition_reward(obs, real_next.clone().index_copy_(1, torch.arange(3), real_next[:, 3:6]))
    cos = torch.nn.functional.cosine_similarity
    return {"reward_grad_norm": float(g_r.norm(dim=1).mean()), "value_grad_norm": float(g_v.norm(dim=1).mean()),
            "cos_reward_value": float(cos(g_r, g_v, dim=1).mean()), "cos_reward_total": float(cos(g_r, g_r + g_v, dim=1).mean()),
            "reward": float(reward.detach().mean()), "real_reward": float(real_reward.mean()), "value": float(value.detach().mean()),
            # the most any stroke sequence could still gain from s: painting the target exactly
            "reward_bound": float(bound.mean())}


# --tiny: the --small cut shrunk to seconds (4 envs, 64 env steps), for the smoke test.
TINY = {"num_envs": 4, "warmup_steps": 32, "batch_size": 8, "buffer_size": 1000, "dataset_limit": 24, "max_episode_steps": 4}


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("--variant", default="as-ddpg-ar-gt", choices=["as-ddpg-ar", "as-ddpg-ar-gt", *ALIASES])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--every", type=int, default=50, help="updates between measurements")
    p.add_argument("--small", action="store_true")
    p.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/paint_gradients"), help="the run folder's parent (runs/<name>)")
    args = parse(p, argv, __spec__.name)
    if args.tiny:
        args.small, args.steps, args.every = True, 64, 2
    overrides = dict(TINY) if args.tiny else {}
    overrides.update(item.split("=", 1) for item in args.set)
    from afterstate_rl.run import LocalRuntime

    torch.set_num_threads(1)
    name = "-".join([args.variant, *(s.replace("=", "") for s in args.set), f"s{args.seed}"]) + ("-small" if args.small else "")
    run_dir = args.out / "runs" / name
    config = run_config(args.variant, args.seed, args.steps, args.small, overrides)
    runtime = LocalRuntime(config, run_dir)
    from afterstate_rl.envs import task_kind

    spec = task_kind(config.task).spec
    learner, update, rows = runtime.agent.policy_learner, runtime.agent.update, []

    def measured_update(batch):
        metrics = update(batch)
        if learner.updates % args.every == 0:
            rows.append({"update": learner.updates, **gradient_stats(learner, batch.to(learner.device).obs, spec)})
        return metrics

    runtime.agent.update = measured_update
    start = time.perf_counter()
    runtime.run()
    evals = [json.loads(p.read_text()) for p in sorted((run_dir / "eval").glob("step_*.json"))]
    result = {"variant": args.variant, "seed": args.seed, "tiny": args.tiny, "run_dir": str(run_dir), "overrides": overrides,
              "wall_s": time.perf_counter() - start, "evals": [(e["env_step"], e["relative_l2"]) for e in evals], "gradients": rows}
    args.json = args.json or args.out / f"{name}.json"
    print(f"{name}: L_T/L_0 at evaluations {[round(e[1], 3) for e in result['evals']]}")
    print("update | |g_r| | |g_v| | cos(g_r, g_v) | cos(g_r, g_r+g_v) | imagined r | real r | gain bound | γV")
    for row in rows[:: max(1, len(rows) // 12)]:
        print(f"{row['update']:6d} | {row['reward_grad_norm']:.2e} | {row['value_grad_norm']:.2e} | "
              f"{row['cos_reward_value']:+.2f} | {row['cos_reward_total']:+.2f} | {row['reward']:+.3f} | {row['real_reward']:+.3f} | "
              f"{row['reward_bound']:.3f} | {row['value']:+.3f}")
    return finish(args, result)


if __name__ == "__main__":
    main()
