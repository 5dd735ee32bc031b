#!/usr/bin/env python
"""Submit one Ray job per seed: one arbitrary command spread over a Ray cluster.

For grids of algorithms x tasks x seeds use ``afterstate sweep --address ...`` instead (run
folders that ``afterstate report`` reads, a placement group per trial, resumable); this helper
stays for submitting any other command once per seed through the job API.

Each seed becomes its own job, ``<command> --seed K --run-dir <run-root>/<name>/seed<K>``,
submitted through the cluster's job API (the dashboard port, reached on 127.0.0.1 through
``ray dashboard CLUSTER.yaml`` or the compose port mapping). Every job reserves
``--entrypoint-num-cpus`` CPUs (and ``--entrypoint-num-gpus`` GPUs), so Ray places each
job's driver on whichever node has them free and queues the rest until some are: the sweep
fills the cluster without oversubscribing it, and an autoscaling cluster grows for it.
With 0 CPUs and 0 GPUs every driver runs on the head node instead.

Usage (from the repo root)::

    python deploy/submit_sweep.py --address http://127.0.0.1:8265 --seeds 0-4 \\
        --name as-sac-pendulum --run-root /app/runs --working-dir . --wait -- \\
        afterstate train --algo as-sac --env Pendulum-v1 --steps 20000

Everything after ``--`` is the command; it must not contain --seed or --run-dir.
Exit status: 0 when every job was submitted (and, with --wait, succeeded), 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
import uuid
from typing import Dict, List, Optional, Sequence

DEFAULT_ADDRESS = "http://127.0.0.1:8265"


def parse_seeds(text: str) -> List[int]:
    """'0-3,7,9' -> [0, 1, 2, 3, 7, 9] (sorted, without repeats)."""
    seeds = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        if sep:
            first, last = int(lo), int(hi)
            if last < first:
                raise ValueError(f"empty seed range {part!r}")
            seeds.update(range(first, last + 1))
        else:
            seeds.add(int(part))
    if not seeds:
        raise ValueError(f"no seeds in {text!r}")
    return sorted(seeds)


def build_entrypoints(
    command: Sequence[str], seeds: Sequence[int], run_root: str, name: str
) -> Dict[int, str]:
    """One shell-quoted entrypoint per seed: the command plus --seed and --run-dir."""
    if not command:
        raise ValueError("no command given after --")
    for flag in ("--seed", "--run-dir"):
        if any(arg == flag or arg.startswith(flag + "=") for arg in command):
            raise ValueError(f"the command must not set {flag}: the sweep sets it per seed")
    root = run_root.rstrip("/") or "/"
    return {
        seed: shlex.join(
            [*command, "--seed", str(seed), "--run-dir", f"{root}/{name}/seed{seed}"]
        )
        for seed in seeds
    }


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="submit_sweep.py",
        description="Submit one Ray job per seed (see the module docstring).",
    )
    p.add_argument(
        "--address",
        default=os.environ.get("RAY_API_SERVER_ADDRESS") or DEFAULT_ADDRESS,
        help="the cluster's job API (default: $RAY_API_SERVER_ADDRESS or %(default)s)",
    )
    p.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,3,7 (default: %(default)s)")
    p.add_argument("--name", default="sweep", help="sweep name, part of ids and run folders")
    p.add_argument(
        "--run-root",
        default="/app/runs",
        help="folder on the cluster's nodes that gets NAME/seedK (default: %(default)s)",
    )
    p.add_argument(
        "--working-dir",
        default=None,
        help="local folder uploaded with each job (.gitignore and .rayignore apply)",
    )
    p.add_argument("--entrypoint-num-cpus", type=float, default=1.0)
    p.add_argument("--entrypoint-num-gpus", type=float, default=0.0)
    p.add_argument("--wait", action="store_true", help="wait for all jobs, report each")
    p.add_argument("--timeout", type=float, default=None, help="seconds to --wait at most")
    p.add_argument("--poll", type=float, default=2.0, help="seconds between status polls")
    p.add_argument("--dry-run", action="store_true", help="print the entrypoints only")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" in argv:
        cut = argv.index("--")
        own, command = argv[:cut], argv[cut + 1 :]
    else:
        own, command = argv, []
    parser = _parser()
    args = parser.parse_args(own)
    try:
        seeds = parse_seeds(args.seeds)
        entrypoints = build_entrypoints(command, seeds, args.run_root, args.name)
    except ValueError as exc:
        parser.error(str(exc))

    if args.dry_run:
        for seed, entrypoint in entrypoints.items():
            print(f"seed {seed}: {entrypoint}")
        return 0

    from ray.job_submission import JobStatus, JobSubmissionClient

    client = JobSubmissionClient(args.address)
    runtime_env = {"working_dir": args.working_dir} if args.working_dir else None
    tag = uuid.uuid4().hex[:6]
    submitted: Dict[int, str] = {}
    for seed, entrypoint in entrypoints.items():
        job_id = client.submit_job(
            entrypoint=entrypoint,
            submission_id=f"{args.name}-seed{seed}-{tag}",
            runtime_env=runtime_env,
            metadata={"sweep": args.name, "seed": str(seed)},
            entrypoint_num_cpus=args.entrypoint_num_cpus or None,
            entrypoint_num_gpus=args.entrypoint_num_gpus or None,
        )
        submitted[seed] = job_id
        print(f"submitted seed {seed}: {job_id}", flush=True)

    if not args.wait:
        print(f"follow one with: ray job logs --address {args.address} --follow <id>")
        return 0

    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    final: Dict[int, JobStatus] = {}
    while len(final) < len(submitted):
        for seed, job_id in submitted.items():
            if seed not in final:
                status = client.get_job_status(job_id)
                if status.is_terminal():
                    final[seed] = status
                    print(f"seed {seed}: {job_id} {status.value}", flush=True)
        if len(final) == len(submitted):
            break
        if deadline is not None and time.monotonic() > deadline:
            for seed, job_id in submitted.items():
                if seed not in final:
                    print(f"seed {seed}: {job_id} still running at --timeout", flush=True)
            return 1
        time.sleep(args.poll)
    return 0 if all(s == JobStatus.SUCCEEDED for s in final.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
