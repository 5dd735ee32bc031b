"""The learning-curve figures `afterstate report` does not give, from the same run folders of an
`afterstate sweep` (configs/sweeps/*.yaml): per label (the report's), mean ± std over seeds of

- the final evaluation (`--metric`: the return, or an evaluation metric such as PaintGym's
  relative_l2, L_T / L_0) and the best one (`--lower-is-better` for relative_l2, the default
  for it), with every seed's curve;
- with `--threshold T`: the env steps to the first evaluation at or above T (over the seeds that
  reach it, and how many do; how many within `--within`);
- with `--early A-B`: the early area, the mean evaluation over env steps A to B.

    python -m benchmarks.learning.curves runs/pendulum-cpu --threshold -200 --early 1000-5100 --within 4100
    python -m benchmarks.learning.curves runs/paint-synthetic --metric relative_l2
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
from afterstate_rl.run.folder import read_stored_flat

from afterstate_rl.report import find_run_folders, variant_label
from benchmarks.harness import finish, parse, parser

_STEP = re.compile(r"^step_(\d+)\.json$")


def curve(run_dir: Path, metric: str) -> tuple[list[int], list[float]]:
    """(env steps, `metric` of each evaluation), by step."""
    points = {}
    for path in (run_dir / "eval").glob("step_*.json"):
        if _STEP.match(path.name):
            record = json.loads(path.read_text())
            points[int(record["env_step"])] = float(record[metric])
    steps = sorted(points)
    return steps, [points[s] for s in steps]


def mean_std(values) -> dict[str, float]:
    a = np.asarray(values, float)
    return {"mean": float(a.mean()), "std": float(a.std())}  # population std, as every table of BENCHMARKS.md


def summarise(runs: list[dict], lower_is_better: bool, threshold: float | None, early: tuple[int, int] | None,
              within: int | None) -> dict:
    best = min if lower_is_better else max
    out = {"seeds": [r["seed"] for r in runs], "final": mean_std([r["values"][-1] for r in runs]),
           "best": mean_std([best(r["values"]) for r in runs]), "curves": {str(r["seed"]): [r["steps"], r["values"]] for r in runs}}
    if threshold is not None:
        reach = [next((s for s, v in zip(r["steps"], r["values"]) if v >= threshold), None) for r in runs]
        reached = [s for s in reach if s is not None]
        out["steps_to_threshold"] = {**(mean_std(reached) if reached else {"mean": None, "std": None}), "reached": len(reached),
                                     "of": len(runs), **({"within": sum(s <= within for s in reached)} if within else {})}
    if early is not None:
        out["early_area"] = mean_std([np.mean([v for s, v in zip(r["steps"], r["values"]) if early[0] <= s <= early[1]]) for r in runs])
    return out


def cell(d: dict | None, digits: int) -> str:
    return "-" if d is None or d.get("mean") is None else f"{d['mean']:.{digits}f} ± {d['std']:.{digits}f}"


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("runs", nargs="+", type=Path, help="run folders, or folders holding them")
    p.add_argument("--metric", default="mean", help="the evaluation record's key (mean: the return; relative_l2, ...)")
    p.add_argument("--lower-is-better", action="store_true", help="best = the lowest (the default for relative_l2)")
    p.add_argument("--threshold", type=float, help="env steps to the first evaluation at or above this")
    p.add_argument("--within", type=int, help="with --threshold: count the seeds that reach it by this env step")
    p.add_argument("--early", help="A-B: the mean evaluation over env steps A to B")
    args = parse(p, argv, __spec__.name)
    early = tuple(int(x) for x in args.early.split("-")) if args.early else None
    lower = args.lower_is_better or args.metric == "relative_l2"
    notes: list[str] = []
    by_label: dict[str, list[dict]] = {}
    for run_dir in find_run_folders(args.runs, notes):
        flat = read_stored_flat(run_dir)
        steps, values = curve(run_dir, args.metric)
        if not steps:
            notes.append(f"{run_dir}: no evaluations, skipped")
            continue
        label = f"{variant_label(flat)} on {flat.get('env')}"
        by_label.setdefault(label, []).append({"seed": int(flat.get("seed", 0)), "steps": steps, "values": values, "run": str(run_dir)})
    if not by_label:
        p.error(f"no run folder with evaluations under {', '.join(map(str, args.runs))}")
    table = {label: summarise(sorted(runs, key=lambda r: r["seed"]), lower, args.threshold, early, args.within)
             for label, runs in by_label.items()}
    digits = 3 if args.metric == "relative_l2" else 1
    print(f"| run | seeds | final {args.metric} | best | steps to {args.threshold} (reached) | early area {args.early} |")
    print("|---|---|---|---|---|---|")
    for label, row in table.items():
        reach = row.get("steps_to_threshold")
        reach_text = f"{cell(reach, 0)} ({reach['reached']}/{reach['of']})" if reach else "-"
        print(f"| {label} | {len(row['seeds'])} | {cell(row['final'], digits)} | {cell(row['best'], digits)} | {reach_text} | "
              f"{cell(row.get('early_area'), 1)} |")
    for note in notes:
        print(f"note: {note}")
    return finish(args, {"tiny": args.tiny, "metric": args.metric, "lower_is_better": lower, "threshold": args.threshold,
                         "early": args.early, "labels": table, "notes": notes})


if __name__ == "__main__":
    main()
