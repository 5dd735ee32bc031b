"""Why a finished PaintGym run paints badly: its actor's strokes measured at the run's last checkpoint.

For each run folder, the last checkpoint is loaded (agent and replay, in a temporary copy of the
folder, so the run is not touched), and on --batches batches of 32 replayed states, at a = μ(s),
`benchmarks.paint.gradients.gradient_stats` measures the imagined reward f_rew(s, μ(s)) beside the renderer's
real reward of the same stroke, γ·V(s, f_trans(s, μ(s))), the gain bound L(s)/L_0 and the
gradients of the actor objective's two terms. A run whose actor exploits its model shows an
imagined reward above the real one; a critic that runs away shows γ·V far above what the actor's
real strokes achieve. One JSON for all runs (--json).

    python -m benchmarks.paint.collapse RUN_FOLDER [RUN_FOLDER ...] --json benchmarks/results/paint_collapse.json
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from afterstate_rl.run import LocalRuntime, RunConfig
from afterstate_rl.run.config import read_yaml_config
from afterstate_rl.envs import task_kind

from benchmarks.harness import finish, parse, parser
from benchmarks.paint.gradients import gradient_stats

COPIED = ("config.yaml", "metrics.parquet", "checkpoints")


def probe(run_dir: Path, batches: int, seed: int = 0) -> dict[str, float] | None:
    """Mean of `gradient_stats` over `batches` replayed batches of 32, at the run's last checkpoint;
    None for a run of a plain baseline (no model to imagine with)."""
    config = RunConfig.from_flat({**read_yaml_config(run_dir / "config.yaml"), "total_steps": 10**9, "progress": False})  # resumable past its end
    if not config.algo.afterstate:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / run_dir.name
        copy.mkdir()
        for name in COPIED:
            source = run_dir / name
            (shutil.copytree if source.is_dir() else shutil.copy)(source, copy / name)
        runtime = LocalRuntime(config, copy, resume=True)
        spec = task_kind(config.task).spec
        learner, rng = runtime.agent.policy_learner, np.random.default_rng(seed)
        rows = [gradient_stats(learner, runtime.replay.sample(32, rng).to(learner.device).obs, spec) for _ in range(batches)]
        result = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        result["env_step"] = runtime.env_step
    evals = sorted((run_dir / "eval").glob("step_*.json"))
    result["final_relative_l2"] = json.loads(evals[-1].read_text())["relative_l2"] if evals else float("nan")
    return result


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("runs", nargs="+", type=Path, help="paint run folders with a checkpoint")
    p.add_argument("--batches", type=int, default=8)
    args = parse(p, argv, __spec__.name)
    if args.tiny:
        args.batches = 1
    torch.set_num_threads(1)
    results = {}
    print("run | final L_T/L_0 | imagined r of μ(s) | real r | γV(s, x̂₁) | gain bound | |g_r| | |g_v| | cos(g_r, g_v)")
    for run_dir in args.runs:
        if not (run_dir / "checkpoints").is_dir():
            print(f"{run_dir}: no checkpoints, skipped")
            continue
        r = probe(run_dir, args.batches)
        if r is None:
            print(f"{run_dir}: not an afterstate run, skipped")
            continue
        results[str(run_dir)] = r
        print(f"{run_dir.name} | {r['final_relative_l2']:.3f} | {r['reward']:+.3f} | {r['real_reward']:+.3f} | {r['value']:+.3f} | "
              f"{r['reward_bound']:.3f} | {r['reward_grad_norm']:.2f} | {r['value_grad_norm']:.2f} | {r['cos_reward_value']:+.2f}", flush=True)
    return finish(args, {"batches": args.batches, "tiny": args.tiny, "runs": results})


if __name__ == "__main__":
    main()
