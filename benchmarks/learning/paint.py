"""PaintGym learning on the embedded synthetic targets at 64×64 on CPU: AS-DDPG against DDPG.

Each run: configs/paint-synthetic.yaml (16 envs, 50 one-stroke steps per episode, small CNN,
cVAE world model for AS-DDPG, γ 0.99 (the paper's), pre-tanh action penalty 0.01, a quarter update per env step),
the same env steps for both algorithms. Every evaluation paints the 20 held-out test targets;
the figure of merit is the final canvas's L2 relative to the blank canvas's, L_T / L_0 (lower is
better; 1 = no better than a blank canvas), mean ± std over seeds of the last evaluation. The
last Fig. 3 grid of each run is copied next to its result.

    python -m benchmarks.learning.paint --seeds 3 --jobs 2 --steps 16000
    python -m benchmarks.learning.paint --report      # the table, and OUT/curves.png (mean ± std band over seeds)
    python -m benchmarks.learning.paint --small --seeds 3 --steps 4000 --variants as-ddpg ddpg as-ddpg-gt \
        --out benchmarks/results/paint_learning_small
    python -m benchmarks.learning.paint --small --seeds 1 --variants as-ddpg-gt --set gamma=0.9 --out /tmp/probe
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from benchmarks.learning.sweep import missing_runs, run_all, sweep_parser

PRESET = "configs/paint-synthetic.yaml"
# --small: the same task cut down until a CPU can show learning in minutes: 32×32 canvases,
# 10-step episodes, half an update per env step, evaluations every 800 env steps.
SMALL = {"canvas_size": 32, "max_episode_steps": 10, "updates_per_step": 0.5, "warmup_steps": 480,
         "buffer_size": 20_000, "dataset_limit": 500, "eval_interval": 800}
VARIANTS = {"as-ddpg": {"algo": "as-ddpg"}, "ddpg": {"algo": "ddpg"}, "as-ddpg-gt": {"algo": "as-ddpg", "models": "ground-truth"},
            "as-td3": {"algo": "as-td3"}}  # as-td3: an ablation (twin critics), not the paper's PaintGym agent
# The as-* entries take the preset's reward_in_actor (true: the AR form, labelled -AR in reports).


def run_config(variant: str, seed: int, out: str, steps: int, overrides: dict | None = None):
    """The RunConfig of one run: the preset, the variant, then `overrides` (default: those saved in
    OUT/overrides.json by --small and --set)."""
    import yaml
    from afterstate_rl.distributed import RunConfig
    from afterstate_rl.distributed.config import flatten_yaml

    if overrides is None:
        overrides_file = Path(out) / "overrides.json"
        overrides = json.loads(overrides_file.read_text()) if overrides_file.exists() else {}
    flat = flatten_yaml(yaml.safe_load(Path(PRESET).read_text()), PRESET)
    flat.update(VARIANTS[variant], seed=seed, total_steps=steps, eval_interval=max(steps // 3, 1), progress=False,
                checkpoint_interval=steps, keep_checkpoints=1)
    flat.update(overrides)
    return RunConfig.from_flat(flat)


def _job(args: tuple[str, int, str, int]) -> None:
    variant, seed, out, steps = args
    import torch
    from afterstate_rl.distributed import LocalRuntime

    torch.set_num_threads(1)
    config = run_config(variant, seed, out, steps)
    out_path = Path(out)
    run_dir = out_path / "runs" / f"{variant}-s{seed}"
    start = time.perf_counter()
    runtime = LocalRuntime(config, run_dir)
    runtime.run()
    evals = sorted((run_dir / "eval").glob("step_*.json"))
    curve = [json.loads(p.read_text()) for p in evals]
    shutil.copy(evals[-1].with_suffix(".png"), out_path / f"{variant}-s{seed}.png")
    result = {"variant": variant, "seed": seed, "env_steps": steps, "updates": runtime.updates,
              "wall_s": time.perf_counter() - start, "steps": [c["env_step"] for c in curve],
              "relative_l2": [c["relative_l2"] for c in curve]}
    if "discriminator_gap" in curve[-1]:  # reward=wgan: D(I, I) − D(C_T, I) of the run's own discriminator
        result["discriminator_gap"] = [c["discriminator_gap"] for c in curve]
    (out_path / f"{variant}-s{seed}.json").write_text(json.dumps(result))
    print(f"{variant} seed {seed}: relative L2 {result['relative_l2'][-1]:.3f} in {result['wall_s']:.0f} s", flush=True)


def report(out: Path) -> str:
    lines = ["| algorithm | seeds | env steps | updates | final L_T/L_0 | best L_T/L_0 | wall s/run |", "|---|---|---|---|---|---|---|"]
    for variant in VARIANTS:
        runs = [json.loads(p.read_text()) for p in sorted(out.glob(f"{variant}-s*.json"))]
        if not runs:
            continue
        final = np.array([r["relative_l2"][-1] for r in runs])
        best = np.array([min(r["relative_l2"]) for r in runs])
        lines.append(f"| {variant} | {len(runs)} | {runs[0]['env_steps']} | {runs[0]['updates']} | {final.mean():.3f} ± {final.std():.3f} | "
                     f"{best.mean():.3f} ± {best.std():.3f} | {np.mean([r['wall_s'] for r in runs]):.0f} |")
        if all("discriminator_gap" in r for r in runs):
            gap = np.array([r["discriminator_gap"][-1] for r in runs])
            lines[-1] += f" D(I, I) − D(C_T, I) {gap.mean():.3f} ± {gap.std():.3f} |"
    return "\n".join(lines)


def plot_curves(out: Path) -> Path | None:
    """OUT/curves.png: L_T/L_0 at each evaluation, mean and a ±1 std band over seeds, one line per
    variant (seeds are averaged where they share evaluation steps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    drawn = False
    for variant in VARIANTS:
        runs = [json.loads(p.read_text()) for p in sorted(out.glob(f"{variant}-s*.json"))]
        if not runs:
            continue
        length = min(len(r["relative_l2"]) for r in runs)
        steps = np.array(runs[0]["steps"][:length])
        curves = np.array([r["relative_l2"][:length] for r in runs])
        mean, std = curves.mean(0), curves.std(0)
        ax.plot(steps, mean, marker="o", label=f"{variant} ({len(runs)} seeds)")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.axhline(1.0, color="grey", linestyle=":", linewidth=1)
    ax.set_xlabel("env steps")
    ax.set_ylabel("L_T / L_0 (held-out targets)")
    ax.legend()
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main() -> None:
    parser = sweep_parser(3, 16_000, ["as-ddpg", "ddpg", "as-ddpg-gt"], "benchmarks/results/paint_learning_gamma099")
    parser.add_argument("--small", action="store_true", help="the SMALL cut of the preset (32x32, 10-step episodes)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="preset keys to change for every run, after --small's (e.g. gamma=0.9 action_penalty=0)")
    args = parser.parse_args()
    overrides = dict(SMALL) if args.small else {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--set {item!r} is not KEY=VALUE")
        overrides[key] = value
    if overrides:
        for variant in args.variants:  # a bad key or value fails here, before anything is written
            run_config(variant, 0, str(args.out), args.steps, overrides)
        args.out.mkdir(parents=True, exist_ok=True)  # saved with the results: a report says which settings made them
        (args.out / "overrides.json").write_text(json.dumps(overrides))
    if not args.report:
        run_all(_job, missing_runs(args), args.jobs)
    print(report(args.out))
    curves = plot_curves(args.out)
    if curves:
        print(f"learning curves: {curves}")


if __name__ == "__main__":
    main()
