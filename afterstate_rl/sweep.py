"""`afterstate sweep`: algorithms (or named variants) × tasks × seeds (× varied keys), each trial an
ordinary run folder that `afterstate report` reads, run in parallel on this machine or on a Ray
cluster, and resumable.

Plan, then run. `plan_sweep` turns a `Grid` into `Trial`s and validates every one of them
(`RunConfig.from_flat`, the error naming the trial) and every run folder already there (one that
holds another config is refused) before anything starts. A trial's folder is
`<out>/<variant>-<env>[-<key>-<value>...]-s<seed>`; its state is read from the folder itself:

- done: its newest checkpoint is at the trial's total_steps or beyond (the runtimes checkpoint at
  the end of a run), so it is skipped;
- resume: a checkpoint before total_steps, continued as `afterstate train --resume DIR --steps N`;
- restart: config.yaml but no checkpoint (killed before its first one): its partial files are
  removed and it starts again;
- new: no config.yaml yet.

`out` may be a store URI (s3://bucket/prefix, gs://...): each trial is then the run store
`<out>/<name>` (`afterstate train --run-dir` of a URI: trained in a local copy under the staging
folder, pushed at every checkpoint), its state read from the store, so a sweep continues on
another machine or cluster, and on a cluster its trials need no shared file system. The journal
(sweep.jsonl) and the trials' logs stay in the local copy of `out` on the machine that ran them.

Executors. Without `--address`, trials of the local runtime run as child processes
(`python -m afterstate_rl.sweep`), as many at once as `jobs` CPUs hold, each taking
its `torch_threads`. With `--address` (or when a trial uses the Ray runtime, for which a local Ray
instance with `jobs` CPUs is started), every trial is a plain Ray task in a placement group of its
own: one bundle of `torch_threads` CPUs (and a GPU for device=cuda) for a local-runtime trial; for
a Ray-runtime trial, bundle 0 for its driver and replay and one bundle per env worker and
learner (`resources.placement_bundles` of `actor_table.actor_requests`, the requests the Ray runtime
makes), so a trial gets all of its actors at once or waits. Ray Tune is not used: its trial
folders, its own checkpoint/restore and its experiment-state resume would sit beside the run
folders and the runtimes' exact checkpoint resume, which already make a trial resumable.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any, Callable, Sequence

from afterstate_rl.distributed.actor_table import actor_requests, driver_node_actors
from afterstate_rl.distributed.resources import check_address, check_resources, placement_bundles
from afterstate_rl.learners.algorithms import UnknownVariantError, variant_keys
from afterstate_rl.run.checkpoint import CheckpointError, list_checkpoints
from afterstate_rl.run.config import ConfigError, RunConfig, compose_preset, read_yaml_config
from afterstate_rl.run.folder import RunLock, read_run_config
from afterstate_rl.run.storage import RunStore, StorageError, is_store_uri, local_path

GRID_KEYS = ("algos", "envs", "seeds", "steps", "config", "set", "vary", "variants")
# Keys a trial may change in a run folder's config without it being another run.
_RUN_ONLY_KEYS = ("total_steps", "progress", "address")
DRIVER_CPUS = 0.25  # a Ray-runtime trial's driver (the coordinator: evaluation, checkpoints)
POLL_S = 1.0
STATUS_EVERY_S = 60.0


@dataclass
class Grid:
    """What to sweep. algos: algorithm or variant names (learners.algorithms' variant table, or `variants`' own); envs: task
    ids, each optionally with its own preset (a path) or its own keys over `config` (a mapping, read
    as part of the preset: keys the trial's algorithm does not read are dropped); seeds: the run seeds; steps: total
    env steps per run (None: the preset's); config: the base preset; sets: keys for every trial;
    vary: key -> values, one trial per combination; variants: extra named variants (name -> keys)."""

    algos: list[str] = field(default_factory=lambda: ["as-sac"])
    envs: dict[str, Path | dict[str, Any] | None] = field(default_factory=dict)  # empty: the preset's env
    seeds: list[int] = field(default_factory=lambda: [0])
    steps: int | None = None
    config: Path | None = None
    sets: dict[str, Any] = field(default_factory=dict)
    vary: dict[str, list[Any]] = field(default_factory=dict)
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass
class Trial:
    """One run of a sweep: its name (the folder's), its flat config and its state (see the module docstring)."""

    name: str
    run_dir: Path  # the folder it trains in: its location, or a store's local copy
    location: str  # where its run folder is: a path, or a store URI (`<out>/<name>`)
    flat: dict[str, Any]
    config: RunConfig
    state: str  # "new", "restart", "resume" or "done"
    step: int = 0  # env step of its newest checkpoint

    @property
    def total_steps(self) -> int:
        return self.config.runtime.total_steps

    def bundles(self) -> list[dict[str, float]]:
        """Its placement group: what it reserves on a Ray cluster (see the module docstring)."""
        rt = self.config.runtime
        if rt.runtime == "ray":
            return placement_bundles(actor_requests(self.config), {"CPU": DRIVER_CPUS}, driver_node_actors(self.config))[0]
        return [{"CPU": float(rt.torch_threads), **({"GPU": 1.0} if rt.device.startswith("cuda") else {})}]


def parse_seeds(value: Any) -> list[int]:
    """5 or "5" -> [0..4] (a count); [0, 3] -> [0, 3]; "0-4,7" -> [0, 1, 2, 3, 4, 7] (one seed K alone: "K-K"); ConfigError otherwise."""
    if isinstance(value, bool):
        raise ConfigError(f"seeds={value!r}: expected a count (5), a list ([0, 3]) or ranges ('0-4,7')")
    if isinstance(value, int):
        if value < 1:
            raise ConfigError(f"seeds={value}: a count of seeds must be >= 1")
        return list(range(value))
    if isinstance(value, (list, tuple)):
        if not value or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
            raise ConfigError(f"seeds={value!r}: a list of seeds holds integers >= 0")
        return sorted(set(value))
    text = str(value).strip()
    if text.isdigit():  # a count, as --seeds 5
        return parse_seeds(int(text))
    seeds: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(","))):
        lo, sep, hi = part.partition("-")
        try:
            first, last = (int(lo), int(hi)) if sep else (int(part), int(part))
        except ValueError:
            raise ConfigError(f"seeds={value!r}: {part!r} is not a seed or a range like 0-4") from None
        if last < first:
            raise ConfigError(f"seeds={value!r}: the range {part!r} is empty")
        seeds.update(range(first, last + 1))
    if not seeds:
        raise ConfigError(f"seeds={value!r}: no seeds")
    return sorted(seeds)


def load_grid(path: Path) -> Grid:
    """A YAML grid file: any of the keys of GRID_KEYS, e.g.

        config: configs/pendulum.yaml      # base preset (paths relative to the working directory)
        algos: [sac, as-sac, as-sac-ar]    # algorithms or variant names
        envs: [Pendulum-v1]                # or {Hopper-v5: configs/mujoco-cpu.yaml, ...}: a preset per env,
                                           # or {Walker2d-v5: {total_steps: 300000}, ...}: keys over `config` per env
        seeds: 5                           # a count, a list or '0-4'
        steps: 200000
        set: {eval_interval: 5000}         # every trial
        vary: {batch_size: [128, 256]}     # one trial per value
        variants: {as-sac-h64: {algo: as-sac, reward_in_actor: false, hidden_sizes: [64, 64]}}
    """
    document = _read_grid_document(path)
    unknown = [k for k in document if k not in GRID_KEYS]
    if unknown:
        raise ConfigError(f"{path}: unknown grid key(s) {', '.join(map(repr, unknown))}; a grid has {', '.join(GRID_KEYS)} "
                          "(config keys go under set: or vary:)")
    grid = Grid()
    if "algos" in document:
        grid.algos = [str(a) for a in _as_list(document["algos"], "algos", path)]
    if "envs" in document:
        envs = document["envs"]
        if isinstance(envs, dict):
            grid.envs = {str(e): None if p is None else dict(p) if isinstance(p, dict) else Path(p) for e, p in envs.items()}
        else:
            grid.envs = {str(e): None for e in _as_list(envs, "envs", path)}
    if "seeds" in document:
        grid.seeds = parse_seeds(document["seeds"])
    if document.get("steps") is not None:
        grid.steps = int(document["steps"])
    if document.get("config") is not None:
        grid.config = Path(document["config"])
    for key, attr in (("set", "sets"), ("vary", "vary"), ("variants", "variants")):
        value = document.get(key) or {}
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: {key}: expected a mapping, got {type(value).__name__}")
        setattr(grid, attr, dict(value))
    for key, values in grid.vary.items():
        grid.vary[key] = _as_list(values, f"vary.{key}", path)
    return grid


def _read_grid_document(path: Path) -> dict[str, Any]:
    import yaml

    try:
        document = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"grid file {path} cannot be read: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"grid file {path} is not valid YAML: {exc}") from None
    if document is None:
        return {}
    if not isinstance(document, dict):
        raise ConfigError(f"grid file {path}: expected a mapping of grid keys, got {type(document).__name__}")
    return document


def _as_list(value: Any, key: str, source: Path | str) -> list[Any]:
    if isinstance(value, (list, tuple)):
        if not value:
            raise ConfigError(f"{source}: {key} is empty")
        return list(value)
    return [value]


def trial_name(variant: str, env: str, seed: int, varied: dict[str, Any]) -> str:
    """`<variant>-<env>[-<key>-<value>...]-s<seed>`, one flat folder name ([A-Za-z0-9._-] only)."""
    parts = [variant, env, *(f"{k}-{','.join(map(str, v)) if isinstance(v, list) else v}" for k, v in varied.items()), f"s{seed}"]
    return re.sub(r"[^A-Za-z0-9._-]", "-", "-".join(parts))


def checkpoint_step(run_dir: Path) -> int | None:
    """Env step of the newest checkpoint of `run_dir` (its folder name, `step_<N>`), None without one."""
    found = list_checkpoints(run_dir)
    return int(found[-1].name.removeprefix("step_")) if found else None


def run_state(run_dir: Path, total_steps: int) -> tuple[str, int]:
    """("new" | "restart" | "resume" | "done", newest checkpoint step): see the module docstring."""
    if not (run_dir / "config.yaml").is_file():
        return "new", 0
    step = checkpoint_step(run_dir)
    if step is None:
        return "restart", 0
    return ("done" if step >= total_steps else "resume"), step


def local_folder(location: str | Path) -> Path:
    """The folder a run or a sweep at `location` is written in here: the path, or a store's local copy."""
    return RunStore(str(location)).local if is_store_uri(location) else local_path(location)


def trial_state(location: str | Path, total_steps: int) -> tuple[str, int]:
    """`run_state` of a run folder at a path or in a store; a store's run has its config.yaml
    brought into the local copy (what a resume and the same-run check read)."""
    if not is_store_uri(location):
        return run_state(local_path(location), total_steps)
    store = RunStore(str(location))
    files = store.remote_files()
    if "config.yaml" not in files:
        return "new", 0
    store.fetch(["config.yaml"])
    step = store.newest_step(files)
    if step < 0:
        return "restart", 0
    return ("done" if step >= total_steps else "resume"), step


def _variant_keys(name: str, grid: Grid) -> dict[str, Any]:
    if name in grid.variants:
        keys = grid.variants[name]
        if not isinstance(keys, dict) or "algo" not in keys:
            raise ConfigError(f"variant {name!r}: expected a mapping of config keys with an algo, got {keys!r}")
        return dict(keys)
    try:
        return variant_keys(name)
    except UnknownVariantError as exc:
        raise ConfigError(f"{exc}; or define one under variants: in a grid file") from None


def _preset(path: Path | None, cache: dict[Path, dict[str, Any]]) -> dict[str, Any]:
    if path is None:
        return {}
    if path not in cache:
        if not path.is_file():
            raise ConfigError(f"preset {path}: no such file")
        cache[path] = read_yaml_config(path)
    return cache[path]


def plan_sweep(grid: Grid, out: str | Path) -> list[Trial]:
    """Every trial of `grid` under `out` (a folder or a store URI), validated, with its state;
    ConfigError (naming the trial) on the first that is wrong, before anything is written."""
    presets: dict[Path, dict[str, Any]] = {}
    base = _preset(grid.config, presets)
    envs = grid.envs or {str(base.get("env", RunConfig().task.env)): None}
    vary_keys = list(grid.vary)
    trials: list[Trial] = []
    seen: dict[str, str] = {}
    for variant, (env, env_preset), values, seed in product(grid.algos, envs.items(), product(*grid.vary.values()), grid.seeds):
        varied = dict(zip(vary_keys, values))
        name = trial_name(variant, env, seed, varied)
        fixed = {**_variant_keys(variant, grid), "env": env, "seed": seed, **({"total_steps": grid.steps} if grid.steps else {}),
                 **grid.sets, **varied, "progress": False}
        try:
            preset = _preset(env_preset, presets) if isinstance(env_preset, Path) else {**base, **(env_preset or {})}
            flat, _ = compose_preset(preset, fixed)
            config = RunConfig.from_flat(flat)
        except ConfigError as exc:
            raise ConfigError(f"trial {name} ({variant} on {env}, seed {seed}{''.join(f', {k}={v}' for k, v in varied.items())}): {exc}") from None
        if name in seen:
            raise ConfigError(f"trial {name} appears twice in the grid (list each algorithm, env and seed once)")
        seen[name] = name
        location = f"{str(out).rstrip('/')}/{name}" if is_store_uri(out) else str(local_path(out) / name)
        run_dir = local_folder(location)
        state, step = trial_state(location, config.runtime.total_steps)
        if state in ("resume", "done", "restart"):
            _check_same_run(run_dir, config, name)
        trials.append(Trial(name, run_dir, location, config.to_flat(), config, state, step))
    return trials


def _check_same_run(run_dir: Path, config: RunConfig, name: str) -> None:
    """ConfigError when the folder holds a run of another config than the trial's."""
    try:
        held = read_run_config(run_dir).to_flat()
    except ConfigError as exc:
        raise ConfigError(f"trial {name}: {run_dir}/config.yaml cannot be read ({exc}); move the folder aside") from None
    wanted = config.to_flat()
    differ = [f"{k}={held.get(k)!r} there, {wanted[k]!r} in the grid" for k in wanted
              if k not in _RUN_ONLY_KEYS and held.get(k) != wanted[k]]
    if differ:
        raise ConfigError(f"trial {name}: {run_dir} holds a run with another config ({'; '.join(differ[:4])}"
                          f"{'; ...' if len(differ) > 4 else ''}); choose another --out or move that folder aside")


# ----- running one trial ----------------------------------------------------------------------
def run_trial(flat: dict[str, Any], location: str | Path) -> dict[str, Any]:
    """Run (or continue) one trial in this process: skip it when done, resume it from its newest
    checkpoint as `afterstate train --resume DIR --steps N` does, or start it (again). `location`:
    its run folder, or a store URI. Returns the last metrics row ({} when it was done already)."""
    run_dir = local_folder(location)
    config = RunConfig.from_flat(flat)
    state, _ = trial_state(location, config.runtime.total_steps)
    if state == "done":
        return {}
    if state == "restart" or (state == "new" and is_store_uri(location) and (run_dir / "config.yaml").exists()):
        RunLock.acquire(run_dir)  # held by this process until its runtime takes it over and releases it
        clear_partial_run(run_dir)
        if is_store_uri(location):
            RunStore(str(location)).clear()
    if state == "resume":
        config = read_run_config(run_dir).replace(total_steps=config.runtime.total_steps, progress=False)
    if config.runtime.runtime == "ray":
        from afterstate_rl.distributed.ray_runtime import RayRuntime

        runtime: Any = RayRuntime(config, location, resume=state == "resume")
    else:
        from afterstate_rl.run.local import LocalRuntime

        runtime = LocalRuntime(config, location, resume=state == "resume")
    return runtime.run()


def clear_partial_run(run_dir: Path) -> None:
    """Remove what a run killed before its first checkpoint left (nothing there can be resumed)."""
    for path in [run_dir / "config.yaml", run_dir / "metrics.parquet", *run_dir.glob("events.out.tfevents.*"), run_dir / "events.jsonl"]:
        path.unlink(missing_ok=True)
    for folder in ("eval", "replay_log", "checkpoints"):
        shutil.rmtree(run_dir / folder, ignore_errors=True)


def _trial_main(argv: Sequence[str]) -> int:
    """`python -m afterstate_rl.sweep LOCATION FLAT_JSON`: one trial, as the local executor starts it."""
    from afterstate_rl.run.interrupts import RunInterrupted

    run_dir, flat = argv[0], json.loads(argv[1])
    try:
        last = run_trial(flat, run_dir)
    except RunInterrupted as exc:
        print(f"afterstate: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    except (ConfigError, CheckpointError) as exc:
        print(f"afterstate: error: {exc}", file=sys.stderr)
        return 2
    except StorageError as exc:
        print(f"afterstate: error: {exc}", file=sys.stderr)
        return 1
    print(f"run folder: {run_dir}  last eval return: {last.get('eval_return')}")
    return 0


# ----- progress ---------------------------------------------------------------------------
def progress_step(trial: Trial) -> int:
    """How far a trial is: the last env step in its metrics.parquet, or its newest checkpoint's."""
    step = checkpoint_step(trial.run_dir) or 0
    path = trial.run_dir / "metrics.parquet"
    if path.is_file():
        try:
            import pyarrow.parquet as pq

            column = pq.read_table(path, columns=["env_step"]).column("env_step").to_pylist()
            step = max(step, int(column[-1])) if column else step
        except Exception:  # being rewritten right now: the checkpoint's step will do
            pass
    return min(step, trial.total_steps)


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s" if m else f"{s}s"


class Progress:
    """The sweep's progress line: runs done / running / left, and an ETA from the env steps
    taken since the sweep started (all running trials together) against those left."""

    def __init__(self, trials: Sequence[Trial], write: Callable[[str], None]) -> None:
        self.trials, self.write = list(trials), write
        self.started = time.monotonic()
        self.start_steps = {t.name: (t.total_steps if t.state == "done" else t.step) for t in self.trials}
        self.last_line, self.last_time = "", 0.0

    def line(self, done: set[str], running: set[str], failed: set[str]) -> str:
        steps = {t.name: t.total_steps if t.name in done else progress_step(t) if t.name in running else self.start_steps[t.name]
                 for t in self.trials}
        made = sum(steps[n] - self.start_steps[n] for n in steps)
        left_steps = sum(t.total_steps - steps[t.name] for t in self.trials if t.name not in done and t.name not in failed)
        elapsed = time.monotonic() - self.started
        eta = "ETA -" if made <= 0 else f"ETA {_duration(left_steps * elapsed / made)}"
        left = len(self.trials) - len(done) - len(running) - len(failed)
        return (f"sweep: {len(done)} done / {len(running)} running / {left} left of {len(self.trials)}"
                f"{f', {len(failed)} failed' if failed else ''}; {eta}")

    def show(self, done: set[str], running: set[str], failed: set[str], force: bool = False) -> None:
        counts = (len(done), len(running), len(failed))
        now = time.monotonic()
        if force or counts != getattr(self, "_counts", None) or now - self.last_time > STATUS_EVERY_S:
            self._counts, self.last_time = counts, now
            self.write(self.line(done, running, failed))


# ----- executors --------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What a sweep did: trial names by outcome; `interrupted` when it was stopped by a signal."""

    done: list[str]
    failed: dict[str, str]  # name -> why
    skipped: list[str]  # done before this sweep started
    interrupted: bool = False


def _journal(out: Path, **record: Any) -> None:
    """One JSON line per trial start / end in <out>/sweep.jsonl."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "sweep.jsonl", "a") as f:
        f.write(json.dumps({"time": time.time(), **record}) + "\n")


def run_sweep(trials: Sequence[Trial], out: str | Path, jobs: int | None = None, address: str | None = None,
              write: Callable[[str], None] = print) -> SweepResult:
    """Run every trial that is not done (see the module docstring for where and how)."""
    out = local_folder(out)  # the journal and the logs: here
    todo = [t for t in trials if t.state != "done"]
    skipped = [t.name for t in trials if t.state == "done"]
    if address is None and all(t.config.runtime.runtime == "local" for t in todo):
        return _run_local(trials, todo, skipped, out, jobs or os.cpu_count() or 1, write)
    return _run_ray(trials, todo, skipped, out, jobs, address, write)


def _run_local(trials: Sequence[Trial], todo: list[Trial], skipped: list[str], out: Path, cpus: int,
               write: Callable[[str], None]) -> SweepResult:
    for t in todo:
        if t.config.runtime.torch_threads > cpus:
            raise ConfigError(f"trial {t.name} needs torch_threads={t.config.runtime.torch_threads} CPUs, more than --jobs {cpus}")
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    progress = Progress(trials, write)
    done, failed_names, running_names = set(skipped), {}, set()
    pending = list(todo)
    running: dict[str, tuple[subprocess.Popen, Trial, Any]] = {}
    interrupted = False
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    stop: list[int] = []

    def request_stop(signum: int, frame: Any) -> None:
        stop.append(signum)
        for proc, _, _ in running.values():  # each child checkpoints at its next safe point (a second signal: at once)
            if proc.poll() is None:
                proc.send_signal(signum)

    try:
        for sig in previous:
            signal.signal(sig, request_stop)
        while pending or running:
            used = sum(t.config.runtime.torch_threads for _, t, _ in running.values())
            while pending and not stop and used + pending[0].config.runtime.torch_threads <= cpus:
                t = pending.pop(0)
                log = open(logs / f"{t.name}.log", "a")
                env = {**os.environ, "OMP_NUM_THREADS": str(t.config.runtime.torch_threads)}
                proc = subprocess.Popen([sys.executable, "-m", "afterstate_rl.sweep", t.location, json.dumps(t.flat)],
                                        stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
                running[t.name] = (proc, t, log)
                running_names.add(t.name)
                used += t.config.runtime.torch_threads
                _journal(out, trial=t.name, event="start", state=t.state, step=t.step)
            if stop and not pending and not running:
                break
            if stop:
                pending.clear()
            for name, (proc, t, log) in list(running.items()):
                code = proc.poll()
                if code is None:
                    continue
                log.close()
                del running[name]
                running_names.discard(name)
                _journal(out, trial=name, event="end", exit_code=code)
                if code == 0:
                    done.add(name)
                elif code in (130, 143) and stop:
                    interrupted = True
                else:
                    failed_names[name] = f"exit code {code}; see {logs / (name + '.log')}"
                    write(f"sweep: {name} failed ({failed_names[name]})")
            progress.show(done, running_names, set(failed_names))
            if running:
                time.sleep(POLL_S)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    interrupted = interrupted or bool(stop)
    progress.show(done, running_names, set(failed_names), force=True)
    return SweepResult(sorted(done - set(skipped)), failed_names, skipped, interrupted)


def local_instance_cpus(todo: Sequence[Trial], jobs: int | None) -> int:
    """The CPUs of the Ray instance a sweep starts on this machine: --jobs (else every core), and
    never fewer than one trial asks for, so `--jobs 1` runs a Ray-runtime trial (its driver and
    actors together) one at a time rather than refusing it."""
    one_trial = max((sum(b.get("CPU", 0.0) for b in t.bundles()) for t in todo), default=0.0)
    return max(jobs or os.cpu_count() or 1, math.ceil(one_trial))


def _run_ray(trials: Sequence[Trial], todo: list[Trial], skipped: list[str], out: Path, jobs: int | None, address: str | None,
             write: Callable[[str], None]) -> SweepResult:
    import ray
    from ray.util.placement_group import placement_group, remove_placement_group
    from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

    started = not ray.is_initialized()
    if started:
        if address is None:  # a new local instance, even where a cluster runs on this machine (ray.init would join it)
            ray.init(address="local", num_cpus=local_instance_cpus(todo, jobs), include_dashboard=False)
        else:
            check_address(address, min((t.config.ray.resource_wait_s for t in trials), default=10.0))
            ray.init(address=address)
    remote_trial = ray.remote(max_retries=0)(run_trial)
    progress = Progress(trials, write)
    done, failed, running_names = set(skipped), {}, set()
    interrupted = False
    try:
        for t in todo:  # each trial alone must fit the cluster, or it would wait forever
            check_resources({f"trial {t.name} bundle {i}": b for i, b in enumerate(t.bundles())}, t.config.ray.resource_wait_s)
        pending = list(todo)
        inflight: dict[Any, tuple[Trial, Any]] = {}
        limit = jobs or math.inf
        while pending or inflight:
            while pending and len(inflight) < limit:
                t = pending.pop(0)
                bundles = t.bundles()
                group = placement_group(bundles, strategy="PACK", name=f"afterstate-sweep-{t.name}")
                strategy = PlacementGroupSchedulingStrategy(group, placement_group_bundle_index=0, placement_group_capture_child_tasks=True)
                cpus = DRIVER_CPUS if t.config.runtime.runtime == "ray" else bundles[0].get("CPU", 0.0)
                gpus = 0.0 if t.config.runtime.runtime == "ray" else bundles[0].get("GPU", 0.0)
                ref = remote_trial.options(scheduling_strategy=strategy, num_cpus=cpus, num_gpus=gpus,
                                           name=f"afterstate-sweep-{t.name}").remote(
                                               t.flat, t.location if is_store_uri(t.location) else str(t.run_dir.resolve()))
                inflight[ref] = (t, group)
            for ref, (t, group) in inflight.items():
                if t.name not in running_names:
                    ready, _ = ray.wait([group.ready()], timeout=0)
                    if ready:
                        running_names.add(t.name)
                        _journal(out, trial=t.name, event="start", state=t.state, step=t.step)
            finished, _ = ray.wait(list(inflight), num_returns=1, timeout=POLL_S)
            for ref in finished:
                t, group = inflight.pop(ref)
                running_names.discard(t.name)
                try:
                    ray.get(ref)
                    done.add(t.name)
                    _journal(out, trial=t.name, event="end", exit_code=0)
                except Exception as exc:  # the trial's own error, raised again here
                    failed[t.name] = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
                    _journal(out, trial=t.name, event="end", exit_code=1, error=failed[t.name])
                    write(f"sweep: {t.name} failed: {failed[t.name]}")
                remove_placement_group(group)
            progress.show(done, running_names, set(failed))
    except KeyboardInterrupt:
        interrupted = True
        write("sweep: interrupted; stopping the running trials (each keeps its newest checkpoint)")
        for ref, (t, group) in inflight.items():
            ray.cancel(ref)
        ray.wait(list(inflight), num_returns=len(inflight), timeout=60)
        for t, group in inflight.values():
            remove_placement_group(group)
    finally:
        if started:
            ray.shutdown()
    progress.show(done, running_names, set(failed), force=True)
    return SweepResult(sorted(done - set(skipped)), failed, skipped, interrupted)


if __name__ == "__main__":
    sys.exit(_trial_main(sys.argv[1:]))
