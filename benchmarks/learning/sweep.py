"""For sweeps of algorithms x tasks x seeds use `afterstate sweep` (distributed/sweep.py): run folders
that `afterstate report` reads, on this machine or a Ray cluster, resumable. This module only keeps
the benchmarks' own JSON-per-run sweeps (their results in BENCHMARKS.md) reproducible.

The seed sweep the learning benchmarks share: flags, and running each missing (variant, seed)
run in its own spawned process, `jobs` at a time. A finished run leaves <out>/<variant>-s<seed>.json,
so an interrupted sweep continues where it stopped."""

from __future__ import annotations

import argparse
import multiprocessing as mp
from collections.abc import Callable
from pathlib import Path


def sweep_parser(seeds: int, steps: int, variants: list[str], out: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=seeds)
    parser.add_argument("--steps", type=int, default=steps, help="env steps per run")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--variants", nargs="*", default=variants)
    parser.add_argument("--out", type=Path, default=Path(out))
    parser.add_argument("--report", action="store_true", help="only print the table of finished runs")
    return parser


def missing_runs(args: argparse.Namespace) -> list[tuple[str, int, str, int]]:
    """(variant, seed, out, steps) of every run not finished yet."""
    args.out.mkdir(parents=True, exist_ok=True)
    return [(v, s, str(args.out), args.steps) for s in range(args.seeds) for v in args.variants
            if not (args.out / f"{v}-s{s}.json").exists()]


def run_all(job: Callable[[tuple[str, int, str, int]], object], todo: list, jobs: int) -> None:
    with mp.get_context("spawn").Pool(jobs, maxtasksperchild=1) as pool:
        for _ in pool.imap_unordered(job, todo):
            pass
