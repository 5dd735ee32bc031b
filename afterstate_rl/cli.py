"""`afterstate` command line: `train`, `eval`, `sweep` and `report`. Turns flags and YAML into a RunConfig, nothing more."""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path
from typing import Sequence

import yaml

from afterstate_rl.run import CheckpointError, ConfigError, LocalRuntime, NonFiniteEnvError, RunConfig, evaluate_run, read_run_config
from afterstate_rl import __version__
from afterstate_rl.run.checkpoint import list_checkpoints
from afterstate_rl.run.config import RayConfig, RuntimeConfig, compose_preset, describe_keys, key_reference_markdown, read_yaml_config
from afterstate_rl.run.folder import RunLock
from afterstate_rl.run.interrupts import RunInterrupted
from afterstate_rl.run.metrics import MetricsError
from afterstate_rl.run.loop import RunStoppedError
from afterstate_rl.report import ReportError, write_report, write_run_archive
from afterstate_rl.distributed.resources import ClusterUnreachableError, ResourceError
from afterstate_rl.run.storage import RunStore, StorageError, is_store_uri, local_path
from afterstate_rl.sweep import GRID_KEYS, Grid, clear_partial_run, load_grid, parse_seeds, plan_sweep, run_sweep
from afterstate_rl.envs import TASKS, TaskConfig
from afterstate_rl.envs.paint import DatasetError
from afterstate_rl.learners import AlgoConfig
from afterstate_rl.learners.algorithms import UnknownVariantError, algorithm_spec, algorithms, variant_keys, variant_table

DEFAULT_VIDEO = Path("<run folder>")  # --video without a path: beside the evaluation's JSON


def epilog() -> str:
    """The names `--algo` and `--env` take: every registered algorithm (those of imported plugin modules too)."""
    names = algorithms()
    return (f"algorithms: {', '.join(names)}\nvariants: {', '.join(v for v in variant_table() if v not in names)}\n"
            f"tasks: {', '.join(TASKS)}; or any Gymnasium env id with Box spaces (Id-v0, or package.module:Id-v0)")


def run_folder_name(algo: str, env: str, seed: int, stamp: str) -> str:
    """`<algo>-<env>-s<seed>-<stamp>` as one flat folder name: `/`, `\\`, `:` and anything else
    outside [A-Za-z0-9._-] become `-` (afterstate_rl/PaintGym-v0 -> afterstate_rl-PaintGym-v0)."""
    return re.sub(r"[^A-Za-z0-9._-]", "-", f"{algo}-{env}-s{seed}-{stamp}")


def _parser() -> argparse.ArgumentParser:
    rt, ray, task, algo = RuntimeConfig(), RayConfig(), TaskConfig(), AlgoConfig()
    parser = argparse.ArgumentParser(prog="afterstate", description="Model-based afterstate RL.", epilog=epilog(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train an agent (AS-SAC on Pendulum-v1 by default)", epilog=epilog(),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    train.add_argument("--algo", help=f"an algorithm or variant name, listed below; a bare as- name is the paper's base form (default {algo.algo})")
    train.add_argument("--env", help=f"a task id, see the list below (default {task.env})")
    train.add_argument("--steps", type=int, help=f"total env steps, summed over parallel envs (default {rt.total_steps}, or the preset's)")
    train.add_argument("--seed", type=int, help=f"run seed, >= 0 (default {rt.seed})")
    train.add_argument("--config", type=Path, help="YAML preset (flat keys, or nested under the sections task, paint, recsim, algo, runtime, ray; default: none, the built-in defaults)")
    train.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override any config key; repeatable")
    train.add_argument("--run-dir", help="run folder: a path, or a store URI (s3://bucket/prefix, gs://..., file://...) the run is "
                                         "mirrored to at every checkpoint (default runs/<algo>-<env>-s<seed>-<time>)")
    train.add_argument("--resume", metavar="RUN_DIR", help="continue this run folder (a path or a store URI) from its latest checkpoint")
    train.add_argument("--no-progress", action="store_true", help="no progress bar (default: a progress bar)")
    train.add_argument("--dry-run", action="store_true",
                       help="print every key's value and where it came from (default, preset, flag), and the run's plan; then exit")
    ray_group = train.add_argument_group("distributed runtime (--runtime ray)")
    ray_group.add_argument("--runtime", choices=["local", "ray"], help=f"local: one process; ray: Ray actors (default {rt.runtime})")
    ray_group.add_argument("--address", help="join this Ray cluster (auto, ray://host:port or host:port); default: start a local one")
    ray_group.add_argument("--num-workers", type=int, help=f"env worker actors (default {ray.num_workers})")
    ray_group.add_argument("--envs-per-worker", type=int, help="envs per worker (default num_envs / num_workers)")
    keys = sub.add_parser("config", help="list every config key: section, type, default and what reads it",
                          description="Every key `--set` and presets take. With --algo / --env, only the keys that "
                                      "algorithm and task read (the others would be refused).")
    keys.add_argument("--algo", help="only the algorithm keys this algorithm or variant reads")
    keys.add_argument("--env", help="only the task keys this task reads")
    keys.add_argument("--markdown", action="store_true", help="every key as README's key reference table")
    ev = sub.add_parser("eval", help="evaluate a run's latest checkpoint")
    ev.add_argument("run_dir", help="a run folder: a path or a store URI")
    ev.add_argument("--episodes", type=int, default=10, help="deterministic episodes (default 10)")
    ev.add_argument("--seed", type=int, help="eval seed (default: the run's eval seed)")
    ev.add_argument("--video", type=Path, nargs="?", const=DEFAULT_VIDEO, metavar="PATH",
                    help="PaintGym: write an MP4 of the first episode, stroke by stroke "
                         "(default path: RUN_DIR/eval/checkpoint_step_<N>.mp4)")
    sw = sub.add_parser("sweep", help="algorithms x tasks x seeds, each an ordinary run folder; parallel, on Ray with --address; resumable",
                        description="Run every trial of a grid (algorithms or named variants x tasks x seeds x --vary values) as "
                                    "run folders OUT/<variant>-<env>-s<seed>. Run the same command again to continue an "
                                    "interrupted sweep: finished runs are skipped, unfinished ones resume from their checkpoints.",
                        epilog=f"variants: {', '.join(variant_table())}\ngrid file keys: {', '.join(GRID_KEYS)}",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("grid", nargs="?", type=Path, help="YAML grid file (configs/sweeps/*.yaml); flags below replace its entries")
    sw.add_argument("--algo", nargs="+", metavar="ALGO", help="algorithms or variant names, e.g. sac as-sac as-sac-ar (default as-sac)")
    sw.add_argument("--env", nargs="+", metavar="ENV", help="task ids (default: the preset's)")
    sw.add_argument("--seeds", help="a count (5: seeds 0-4), or seeds and ranges (0-2,7) (default 1)")
    sw.add_argument("--steps", type=int, help="total env steps per run (default: the preset's)")
    sw.add_argument("--config", type=Path, help="YAML preset every trial starts from")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="a config key for every trial; repeatable")
    sw.add_argument("--vary", action="append", default=[], metavar="KEY=[V1,V2]",
                    help="one trial per value of KEY (a YAML list); repeatable: the product of all")
    sw.add_argument("--out", default="runs/sweep", help="folder of the run folders, or a store URI (s3://bucket/prefix, gs://...) "
                                                       "each trial's run folder is mirrored to (default runs/sweep); on a cluster, "
                                                       "a store URI or an absolute path every node shares")
    sw.add_argument("--jobs", type=int, help="this machine: CPUs to fill (default: all); with --address: trials at once (default: as the cluster holds)")
    sw.add_argument("--address", help="run the trials as Ray tasks on this cluster (auto, ray://host:port or host:port)")
    sw.add_argument("--dry-run", action="store_true", help="list the trials and their state, run nothing")
    rep = sub.add_parser("report", help="tables and figures of the paper from run folders (nothing is re-run)",
                         description="Final-return table (Markdown and CSV), learning curves, Fig. 4 (Q landscape), Fig. 6 "
                                     "(learned vs GT models) and Fig. 3 (paint grids) from run folders.")
    rep.add_argument("runs", nargs="+", metavar="RUNS",
                     help="run folders, folders holding run folders (e.g. runs), .tar.gz archives of run folders, or a "
                          "store URI holding run folders (s3://bucket/prefix, gs://...; credentials from the environment)")
    rep.add_argument("--archive", type=Path, metavar="FILE.tar.gz",
                     help="instead of a report: pack the run folders into one archive of what a report reads (config, metrics, evaluations)")
    rep.add_argument("--out", type=Path, default=Path("report"), help="report folder (default report)")
    rep.add_argument("--columns", help="comma-separated labels, in order (e.g. AS-SAC,AS-SAC-SingleInput,AS-SAC-Latent,AS-SAC-AR); "
                                       "default: every label found")
    return parser


def _train_config(args: argparse.Namespace, dry_run: bool = False) -> tuple[RunConfig, Path, bool]:
    """The run's config and folder, validated; raises ConfigError before anything is written
    (`dry_run`: nothing is, even for a folder that would restart). `--run-dir` / `--resume` are
    local paths here (`_run_locations` turned store URIs into their local copies)."""
    _as_paths(args)
    flat: dict = {}
    if args.resume is not None:
        conflicting = [f"--{n.replace('_', '-')}" for n in ("algo", "env", "seed", "config", "run_dir", "runtime", "num_workers",
                                                             "envs_per_worker") if getattr(args, n) is not None]
        if conflicting or args.overrides:
            raise ConfigError(f"--resume continues a run with its own config; it takes only --steps, not {' '.join(conflicting + (['--set'] if args.overrides else []))}")
        config = read_run_config(args.resume)
        RunLock.check(args.resume)
        if not list_checkpoints(args.resume) and not dry_run:  # stopped before its first checkpoint: nothing to continue, so it starts again
            RunLock.acquire(args.resume)  # held until the runtime takes it over: no other driver clears or starts it
            clear_partial_run(args.resume)
            print(f"afterstate: note: {args.resume} holds no checkpoint (stopped before its first): starting it again from step 0 "
                  "with its config", file=sys.stderr)
            if args.steps is not None:
                config = config.replace(total_steps=args.steps)
            if args.no_progress:
                config = config.replace(progress=False)
            return config, args.resume, False
        if args.steps is not None:
            config = config.replace(total_steps=args.steps)
        if args.address is not None:  # the cluster may differ from the one the run started on
            config = config.replace(address=args.address)
        if args.no_progress:
            config = config.replace(progress=False)
        return config, args.resume, True
    preset: dict = {}
    if args.config is not None:
        if not args.config.is_file():
            raise ConfigError(f"--config {args.config}: no such file")
        preset = read_yaml_config(args.config)
    if args.algo is not None:  # a name means the keys of its variant, as in `afterstate sweep`
        try:
            flat.update(variant_keys(args.algo))
        except UnknownVariantError as exc:
            raise ConfigError(str(exc)) from None
    for name, key in _FLAG_KEYS:
        if getattr(args, name) is not None:
            flat[key] = getattr(args, name)
    for item in args.overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        try:
            flat[key.strip()] = yaml.safe_load(value) if value.strip() else value
        except yaml.YAMLError:
            raise ConfigError(f"--set {item!r}: the value is not valid YAML (lists are written [1, 2], strings may be quoted)") from None
    if args.no_progress:
        flat["progress"] = False
    flat, dropped = compose_preset(preset, flat)
    if dropped:
        print(f"afterstate: note: left out {', '.join(dropped)} of {args.config}: {flat.get('algo')} on {flat.get('env', preset.get('env'))} "
              "does not read them", file=sys.stderr)
    config = RunConfig.from_flat(flat)
    run_dir = args.run_dir or Path("runs") / run_folder_name(args.algo or config.algo.algo, config.task.env, config.runtime.seed,
                                                             time.strftime("%Y%m%d-%H%M%S"))
    if (run_dir / "config.yaml").exists():
        RunLock.check(run_dir)
        raise ConfigError(f"run folder {run_dir} already holds a run; continue it with --resume {run_dir} or choose another --run-dir")
    return config, run_dir, False


_FLAG_KEYS = (("env", "env"), ("steps", "total_steps"), ("seed", "seed"), ("runtime", "runtime"), ("address", "address"),
              ("num_workers", "num_workers"), ("envs_per_worker", "envs_per_worker"))


def _as_paths(args: argparse.Namespace) -> None:
    for name in ("run_dir", "resume"):
        if isinstance(getattr(args, name), str):
            setattr(args, name, local_path(getattr(args, name)))


def _key_sources(args: argparse.Namespace) -> dict[str, str]:
    """Where each key `_train_config` set came from: the preset, --algo's variant, a flag, --set
    (later wins, as there); keys absent here are the defaults."""
    _as_paths(args)
    if args.resume is not None:
        sources = {k: f"{args.resume / 'config.yaml'}" for k in read_yaml_config(args.resume / "config.yaml")}
        if args.steps is not None:
            sources["total_steps"] = "--steps"
        return sources
    sources = {k: f"preset {args.config}" for k in (read_yaml_config(args.config) if args.config is not None else {})}
    if args.algo is not None:
        sources.update({k: f"--algo {args.algo}" for k in variant_keys(args.algo)})
    sources.update({key: f"--{name.replace('_', '-')}" for name, key in _FLAG_KEYS if getattr(args, name) is not None})
    sources.update({item.partition("=")[0].strip(): "--set" for item in args.overrides})
    if args.no_progress:
        sources["progress"] = "--no-progress"
    return sources


def _reads(config: RunConfig, row: dict[str, str]) -> bool:
    """Whether the run of `config` reads the key of a `describe_keys` row."""
    if row["section"] == "algo":
        return config.algo.spec.reads(row["key"])
    return row["section"] in config.sections_read()


def _print_plan(config: RunConfig, run_dir: Path, resume: bool, sources: dict[str, str]) -> None:
    rows = describe_keys(config, sources)
    width = max(len(r["key"]) for r in rows)
    for section in config.sections_read():
        print(f"{section}:")
        for r in (r for r in rows if r["section"] == section and _reads(config, r)):
            print(f"  {r['key']:<{width}}  {r['value']:<24} {r['from']}")
    rt, algo = config.runtime, config.algo
    label = algo.spec.label(algo.spec, config.to_flat().__getitem__, config.task.env)
    print(f"plan: {'resume' if resume else 'train'} {label} ({algo.spec.summary}) on {config.task.env} to {rt.total_steps} env steps "
          f"in {run_dir}; runtime {rt.runtime}")
    if rt.runtime == "ray":
        from afterstate_rl.distributed.actor_table import actor_requests

        for name, request in actor_requests(config).items():
            print(f"  actor {name}: " + ", ".join(f"{k} {v:g}" for k, v in request.items() if v))
        limiter = config.ray_plan.limiter
        print(f"  rate limiter: {'off' if limiter is None else f'{limiter[0]:g} sampled transitions per inserted one (updates_per_step '}"
              f"{'' if limiter is None else f'{rt.updates_per_step:g} x batch_size {algo.batch_size}) per learner, tolerance {limiter[1]:g}'}")
    else:
        print(f"  one process: {config.task.num_envs} envs, {rt.updates_per_step:g} updates per env step after {rt.warmup_steps} "
              f"warm-up steps, {rt.torch_threads} torch thread(s) on {rt.device}")


def _list_keys(args: argparse.Namespace) -> None:
    if args.markdown:
        print(key_reference_markdown(), end="")
        return
    spec = None
    if args.algo is not None:
        try:
            spec = algorithm_spec(variant_keys(args.algo)["algo"])
        except UnknownVariantError as exc:
            raise ConfigError(str(exc)) from None
    task = RunConfig.from_flat({"env": args.env, **({"algo": spec.name} if spec else {})}).task if args.env is not None else None
    rows = describe_keys()
    for r in rows:
        if spec is not None and r["section"] == "algo" and not spec.reads(r["key"]):
            continue
        if task is not None and r["read by"].startswith("env ") and r["read by"] != f"env {task.env}":
            continue
        print(f"{r['section']:<8} {r['key']:<22} {r['type']:<14} {r['default']:<18} {r['read by']}: {r['meaning']}")
    if spec is not None:
        for key, default in spec.options.items():
            print(f"{'algo':<8} {key:<22} {type(default).__name__:<14} {str(default):<18} {spec.name} (its own key)")


def _sweep_grid(args: argparse.Namespace) -> Grid:
    """The grid file (if any) with the flags on top; ConfigError for a bad value."""
    grid = load_grid(args.grid) if args.grid is not None else Grid()
    if args.algo:
        grid.algos = list(args.algo)
    if args.env:
        grid.envs = {e: None for e in args.env}
    if args.seeds is not None:
        grid.seeds = parse_seeds(args.seeds)
    if args.steps is not None:
        grid.steps = args.steps
    if args.config is not None:
        grid.config = args.config
    for item in args.overrides:
        key, value = _key_value("--set", item)
        grid.sets[key] = value
    for item in args.vary:
        key, value = _key_value("--vary", item)
        if not isinstance(value, list) or not value:
            raise ConfigError(f"--vary {item!r}: expected KEY=[V1, V2, ...], a YAML list of the values to sweep")
        grid.vary[key] = value
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    return grid


def _key_value(flag: str, item: str) -> tuple[str, object]:
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE")
    try:
        return key.strip(), (yaml.safe_load(value) if value.strip() else value)
    except yaml.YAMLError:
        raise ConfigError(f"{flag} {item!r}: the value is not valid YAML (lists are written [1, 2], strings may be quoted)") from None


def _sweep(args: argparse.Namespace) -> int:
    trials = plan_sweep(_sweep_grid(args), args.out)  # every trial validated before anything runs
    states = {s: [t for t in trials if t.state == s] for s in ("done", "resume", "restart", "new")}
    print(f"sweep {args.out}: {len(trials)} runs: {len(states['done'])} done (skipped), {len(states['resume'])} to resume, "
          f"{len(states['new']) + len(states['restart'])} to start")
    if args.dry_run:
        for t in trials:
            at = f" at step {t.step}" if t.state in ("resume", "done") else ""
            print(f"  {t.name}: {t.state}{at} of {t.total_steps}")
        return 0
    result = run_sweep(trials, args.out, args.jobs, args.address)
    for name, why in result.failed.items():
        print(f"afterstate: error: run {str(args.out).rstrip('/')}/{name} failed: {why}", file=sys.stderr)
    if result.interrupted:
        print(f"afterstate: sweep interrupted; continue it with the same command (finished runs are skipped)", file=sys.stderr)
        return 130
    print(f"sweep {args.out}: {len(result.done)} run(s) finished now, {len(result.skipped)} were done; "
          f"report with: afterstate report {args.out}")
    return 1 if result.failed else 0


def _run_locations(args: argparse.Namespace) -> RunStore | None:
    """`--run-dir` / `--resume` as local Paths; for a store URI, its RunStore (checked, and for a
    resume the run pulled into its local copy), whose local copy the paths then name."""
    store = None
    if args.resume is not None and is_store_uri(args.resume):
        store = RunStore(args.resume)
        store.check(must_hold_run=True)
        store.pull()
        args.resume = store.local
    elif args.resume is not None:
        args.resume = local_path(args.resume)
    if args.run_dir is not None and is_store_uri(args.run_dir):
        store = RunStore(args.run_dir)
        if not args.dry_run:
            store.check(must_hold_run=False)
        if (store.local / "config.yaml").exists():
            raise ConfigError(f"the local copy {store.local} of {store.uri} holds a run the store does not: continue it with "
                              f"--resume {store.uri} (it is pushed there), or remove the local copy")
        args.run_dir = store.local
    elif args.run_dir is not None:
        args.run_dir = local_path(args.run_dir)
    return store


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "train":
            store = _run_locations(args)
            if args.dry_run:  # nothing is written: no lock, no restart of a folder without checkpoints
                config, run_dir, resume = _train_config(args, dry_run=True)
                _print_plan(config, run_dir, resume, _key_sources(args))
                return 0
            config, run_dir, resume = _train_config(args)
            try:
                if config.runtime.runtime == "ray":
                    from afterstate_rl.distributed.ray_runtime import RayRuntime

                    runtime = RayRuntime(config, run_dir, resume=resume, run_store=store)
                else:
                    runtime = LocalRuntime(config, run_dir, resume=resume, run_store=store)
            except KeyboardInterrupt:  # while envs, data sets and networks are built: nothing has trained
                print(f"afterstate: stopped before the run started (Ctrl-C while it was being built): nothing was trained in "
                      f"{run_dir}; run the same command again (or --resume {run_dir}, which starts a run without checkpoints again)",
                      file=sys.stderr)
                return 130
            last = runtime.run()
            where = f"{store.uri} (local copy {run_dir})" if store is not None else run_dir
            print(f"run folder: {where}  env steps: {runtime.env_step}  last eval return: {last.get('eval_return')}")
        elif args.command == "sweep":
            return _sweep(args)
        elif args.command == "config":
            _list_keys(args)
        elif args.command == "report" and args.archive is not None:
            packed = write_run_archive(args.runs, args.archive)
            print(f"wrote {args.archive}: {len(packed)} run folder(s)")
        elif args.command == "report":
            columns = [c.strip() for c in args.columns.split(",") if c.strip()] if args.columns else None
            report = write_report(args.runs, args.out, columns)
            for note in report.notes:
                print(f"afterstate: note: {note}", file=sys.stderr)
            print(f"{len(report.table.tasks)} task(s) x {len(report.table.labels)} label(s): {', '.join(report.table.labels)}")
            print(f"wrote {', '.join(map(str, report.written))}")
        else:
            def show(r: dict) -> None:
                print(f"{args.run_dir} at env step {r['env_step']}: return {r['mean']:.2f} ± {r['std']:.2f} over {r['episodes']} episodes",
                      flush=True)

            store = RunStore(args.run_dir) if is_store_uri(args.run_dir) else None
            if store is not None:
                store.check(must_hold_run=True)
                store.pull()
            run_dir = store.local if store is not None else local_path(args.run_dir)
            record = evaluate_run(run_dir, args.episodes, args.seed, args.video, default_video=DEFAULT_VIDEO, on_result=show)
            if store is not None:
                store.push()
            print(f"wrote {record['written']}" + (f" (and to {store.uri})" if store is not None else ""))
    except RunInterrupted as exc:
        print(f"afterstate: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:  # a second Ctrl-C, before the run reached a safe point
        print("afterstate: stopped at once on a second interrupt; the newest checkpoint is the run's last", file=sys.stderr)
        return 130
    except (ConfigError, CheckpointError, DatasetError, ResourceError, MetricsError, ReportError) as exc:
        print(f"afterstate: error: {exc}", file=sys.stderr)
        return 2
    except NonFiniteEnvError as exc:
        print(f"afterstate: error: {exc}", file=sys.stderr)
        return 1
    except (ClusterUnreachableError, StorageError, RunStoppedError) as exc:
        print(f"afterstate: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # the reader of our output closed it (`afterstate config | head`): nothing to report
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's exit flush must not raise again
        return 0
    except OSError as exc:  # disk full, read-only, not a directory, permission: the environment, not the input
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"afterstate: error: {where}{exc.strerror or exc} ({type(exc).__name__}); what was written before stays "
              "(a run's checkpoints, metrics and evaluations up to the failure)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
