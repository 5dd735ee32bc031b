"""What every benchmark shares: one timer, one peak-compute measure and one result writer.

- `interleaved_medians`: contenders measured in interleaved rounds, the median round counts. On a
  shared 2-core machine speed drifts by 10-30% within minutes; interleaving puts that drift on
  every contender alike. `rate_of` turns a unit of work into a contender.
- `sgemm_gflops`: the single-thread float32 matmul rate, the compute limit the speed figures are
  read against (`side` × `side` matrices, median of interleaved rounds as any contender).
- `write_result`: the JSON of a run, stamped with the date, the git commit, the CPU model, the
  core count, the torch and Ray versions and the exact command.
- `parser` / `parse`: the flags every script takes: `--tiny` (a few seconds, for the smoke tests;
  no figure comes from it) and `--json` (where the result goes).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import statistics
import subprocess
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
STAMP_KEYS = ("date", "commit", "cpu", "cores", "torch", "ray", "command")

Contender = Callable[[int], float]  # run(n): n units of work, returns units per second


def rate_of(work: Callable[[], Any], units: float = 1.0, sync: Callable[[], Any] | None = None) -> Contender:
    """A contender from one call of `work` worth `units` (transitions, strokes, GFLOP, ...):
    run(n) makes n calls (then `sync()`, e.g. torch.cuda.synchronize) and returns units per second."""

    def run(n: int) -> float:
        start = time.perf_counter()
        for _ in range(n):
            work()
        if sync is not None:
            sync()
        return n * units / (time.perf_counter() - start)

    return run


def interleaved_medians(runs: dict[str, Contender], n: int, rounds: int, warmup: int = 0) -> dict[str, dict]:
    """Every contender once per round, `rounds` rounds of `n` units each (after one warm-up call of
    `warmup` units where warmup > 0): {name: {"median": rate, "rounds": [rate, ...]}}."""
    if rounds < 1 or n < 1:
        raise ValueError(f"rounds={rounds}, n={n}: both must be >= 1")
    if warmup:
        for run in runs.values():
            run(warmup)
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            rates[name].append(run(n))
    return {name: {"median": float(statistics.median(r)), "rounds": r} for name, r in rates.items()}


def sgemm_gflops(side: int = 256, calls: int = 200, rounds: int = 3) -> float:
    """GFLOP/s of a float32 `side` × `side` matmul on this thread, median of `rounds` rounds of `calls`."""
    import torch

    a, b = torch.randn(side, side), torch.randn(side, side)
    contender = rate_of(lambda: a @ b, units=2 * side**3 / 1e9)
    return interleaved_medians({"sgemm": contender}, calls, rounds, warmup=max(1, calls // 10))["sgemm"]["median"]


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return out + ("-dirty" if dirty else "")


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def stamp(command: str) -> dict[str, Any]:
    """Where and how a result was made: date, commit, CPU model, cores, torch and Ray versions, command."""
    return {"date": datetime.date.today().isoformat(), "commit": _commit(), "cpu": _cpu_model(),
            "cores": {"machine": os.cpu_count(), "usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None},
            "torch": _version("torch"), "ray": _version("ray"), "command": command}


def write_result(path: str | os.PathLike | None, results: dict[str, Any], command: str) -> dict[str, Any]:
    """`results` under the stamp (`stamp(command)`), written as JSON to `path` (nothing written
    where path is None); returns the stamped result."""
    stamped = {**stamp(command), **{k: v for k, v in results.items() if k not in STAMP_KEYS}}
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(stamped, indent=1, default=str))
        print(f"wrote {path}")
    return json.loads(json.dumps(stamped, default=str))  # as the file holds it


def parser(doc: str | None, json_default: str | None = None) -> argparse.ArgumentParser:
    """A script's parser with the shared flags: --tiny and --json."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tiny", action="store_true", help="a few seconds' run for the smoke tests (no figure comes from it)")
    p.add_argument("--json", type=Path, default=Path(json_default) if json_default else None, help="the result file")
    return p


def parse(p: argparse.ArgumentParser, argv: Sequence[str] | None, module: str) -> argparse.Namespace:
    """Parsed flags, with `command`: the exact command line, `python -m <module> <args>`."""
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    if args.tiny and args.json is not None and args.json == p.get_default("json"):
        args.json = None  # a tiny run never overwrites a result file of benchmarks/results; give --json to keep it
    args.command = shlex.join(["python", "-m", module.removesuffix(".__main__"), *argv])
    return args


def finish(args: argparse.Namespace, results: dict[str, Any]) -> dict[str, Any]:
    """The end of every script's main: the stamped result, written to --json."""
    return write_result(args.json, results, args.command)
