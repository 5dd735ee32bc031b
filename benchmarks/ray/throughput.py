"""The Ray runtime against the local one, side by side in one run on this machine.

1. Replay: insert and sample transitions/s of Humanoid-v5 transitions (348-d observations, 17-d
   actions, float32) through Ray calls to a ReplayActor (limiter off, two calls in flight as an
   env worker or learner keeps them), against the same replay in this process; the same for
   PaintGym's 64×64 canvas replay.
2. Collection: the raw vector env (16 HalfCheetah-v5 envs, random actions, one process), the
   local runtime's collector (policy actions, into replay), and the Ray env workers alone (2
   workers × 8 envs acting with a published actor into the replay actor, no learners).
3. Runtimes: HalfCheetah-v5 AS-SAC, batch 256, [256, 256]: env steps/s and policy updates/s of
   `--runtime local` and `--runtime ray` (2 workers, limiter at the local runtime's 1 update per
   env step), measured over the same window of env steps after warm-up, with each Ray actor's
   busy and blocked fractions, so that a missed goal shows what limits it.
4. PaintGym (`--paint`): configs/paint-synthetic.yaml (64×64, 16 envs, AS-DDPG with the cVAE, a
   quarter update per env step), local against Ray over the same window.
5. MBPO (`--mbpo`): configs/mbpo-hopper-cpu.yaml (one env, a fit every 1000 env steps, 2 SAC
   updates per env step), local against Ray with one env worker, over the same window after the
   warm-up: the Ray model learner fits while the policy learner trains, the local runtime stops
   for each fit. Also the fit lag the Ray run logged. `--mbpo-model original` gives the cut the
   original's model side (a fit every 250 env steps to early stopping, 100K rollout start
   states), where the fits are most of the work.

Rates are medians of interleaved rounds (`benchmarks.harness`); the figures up to 2026-12-16 were
each one timed window of a few seconds.

    python -m benchmarks.ray.throughput [--steps 4000] [--json out.json]
    python -m benchmarks.ray.throughput --paint [--steps 2400] [--paint-workers 1 2 4] [--json out.json]
    python -m benchmarks.ray.throughput --mbpo [--steps 9000] [--algo mbpo] [--mbpo-model cut|original] [--json out.json]
    python -m benchmarks.ray.throughput --tiny --json /tmp/r.json   # the smoke test: every part, tiny
"""

from __future__ import annotations

import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import ray
import torch
from afterstate_rl.replay import make_replay
from afterstate_rl.run import LocalRuntime, RunConfig
from afterstate_rl.distributed.env_worker import EnvWorker
from afterstate_rl.distributed.replay_actor import ReplayActor
from afterstate_rl.distributed.weight_store import WeightStore
from afterstate_rl.distributed.ray_runtime import RayRuntime
from afterstate_rl.envs import make_vector, task_kind
from afterstate_rl.learners import Policy

from benchmarks.harness import Contender, finish, interleaved_medians, parse, rate_of
from benchmarks.harness import parser as harness_parser

HALFCHEETAH = {"env": "HalfCheetah-v5", "algo": "as-sac", "num_envs": 16}
PAINT_PRESET = "configs/paint-synthetic.yaml"
MBPO_PRESET = "configs/mbpo-hopper-cpu.yaml"


def pipelined(submit, per_call: int) -> Contender:
    """A contender of Ray calls `submit()` kept two in flight, as env workers and learners keep them:
    run(n) makes n calls and returns transitions/s."""

    def run(n: int) -> float:
        inflight, start = [], time.perf_counter()
        for _ in range(n):
            inflight.append(submit())
            if len(inflight) >= 2:
                ray.get(inflight.pop(0))
        ray.get(inflight)
        return n * per_call / (time.perf_counter() - start)

    return run


def replay_rates(flat: dict, chunk_steps: int, batch: int = 256, batches: int = 8, calls: int = 200, rounds: int = 3) -> dict:
    """In-process and Ray insert/sample rates of the task's replay, chunks of real collected rows."""
    config = RunConfig.from_flat({**flat, "runtime": "ray", "rate_limiter": False, "num_workers": 1, "warmup_steps": 0,
                                  "batch_size": batch})
    kind = task_kind(config.task)
    collector = kind.collector(kind.make_vector(config.ray_plan.envs_per_worker, 0), 0)
    chunk = collector.collect(None, chunk_steps)
    local = make_replay(kind.storage(config.ray_plan.envs_per_worker), config.runtime.buffer_size)
    rng = np.random.default_rng(0)
    out = {"chunk": len(chunk)}
    local_rates = interleaved_medians({"local_insert": rate_of(lambda: local.add(chunk), len(chunk)),
                                       "local_sample": rate_of(lambda: local.sample(batch, rng, batches), batch * batches)},
                                      calls, rounds, warmup=1)
    out.update({k: v["median"] for k, v in local_rates.items()})
    chunk_ref = ray.put(chunk)  # put once, as an env worker's chunk is shipped
    for logged in (False, True):  # the write-ahead log's cost: the same inserts with and without it
        with tempfile.TemporaryDirectory() as tmp:
            actor = ReplayActor.remote(config.replace(replay_log=logged), ("policy",), tmp)
            ray.get(actor.stats.remote())
            seq = iter(range(10**9))  # chunk ids: each insert a new chunk, as an env worker numbers them
            key = "ray_insert" if logged else "ray_insert_no_log"
            runs = {key: pipelined(lambda: actor.insert.remote(chunk_ref, (0, 0, next(seq))), len(chunk))}
            if logged:
                runs["ray_sample"] = pipelined(lambda: actor.sample.remote("policy", batch, batches), batch * batches)
            out.update({k: v["median"] for k, v in interleaved_medians(runs, calls, rounds, warmup=1).items()})
            ray.kill(actor)
    return out


def collection_rates(vector_steps: int = 300) -> dict[str, float]:
    """Env steps/s of the raw vector env (16 HalfCheetah envs, random actions) and of the local
    runtime's collector (policy actions, into replay), interleaved."""
    env = make_vector("HalfCheetah-v5", 16, 0)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (16, 6)).astype(np.float32)
    config = RunConfig.from_flat({**HALFCHEETAH, "warmup_steps": 0, "progress": False, "buffer_size": 2 * vector_steps * 16 + 1})
    with tempfile.TemporaryDirectory() as tmp:
        runtime = LocalRuntime(config, tmp)
        runs = {"raw_env_steps_per_s": rate_of(lambda: env.step(actions), 16),
                "local_collector_env_steps_per_s": rate_of(lambda: runtime.collect(1), 16)}  # one vector step into replay, as the local loop does
        return {k: v["median"] for k, v in interleaved_medians(runs, vector_steps, 1).items()}


def env_workers_rate(seconds: float = 8.0) -> dict:
    """2 EnvWorkers × 8 envs acting with a published actor into the replay actor, no learners."""
    config = RunConfig.from_flat({**HALFCHEETAH, "runtime": "ray", "num_workers": 2, "rate_limiter": False, "warmup_steps": 0,
                                  "total_steps": 10**9, "buffer_size": 200_000})
    kind = task_kind(config.task)
    with tempfile.TemporaryDirectory() as tmp:
        store = WeightStore.remote()
        replay = ReplayActor.remote(config, ("policy",), tmp)
        store.publish.remote("actor", 0, Policy(config.algo, kind.obs_shape, kind.act_dim).actor.state_dict())
        workers = [EnvWorker.remote(config, i, replay, store) for i in range(2)]
        runs = [w.run.remote() for w in workers]
        time.sleep(2.0)  # start-up
        before = ray.get([w.stats.remote() for w in workers])
        time.sleep(seconds)
        after = ray.get([w.stats.remote() for w in workers])
        for w in workers:
            w.stop.remote()
        ray.wait(runs, num_returns=len(runs), timeout=30)
        for actor in [*workers, replay, store]:
            ray.kill(actor)
    steps = sum(a["env_steps"] - b["env_steps"] for a, b in zip(after, before))
    return {"env_steps_per_s": steps / seconds, "busy_fraction": [a["busy_fraction"] for a in after],
            "blocked_fraction": [a["blocked_fraction"] for a in after]}


def window_rates(run_dir: Path, after: int) -> dict:
    rows = [r for r in pq.read_table(run_dir / "metrics.parquet").to_pylist() if r["env_step"] >= after]
    if len(rows) < 2 or rows[-1]["wall_time"] <= rows[0]["wall_time"]:
        raise RuntimeError(f"{run_dir}: too few metrics rows after env step {after}; run longer")
    first, last = rows[0], rows[-1]
    dt = last["wall_time"] - first["wall_time"]
    out = {"env_steps_per_s": (last["env_step"] - first["env_step"]) / dt, "updates_per_s": (last["updates"] - first["updates"]) / dt}
    out.update({k: v for k, v in last.items() if k.endswith("_fraction") or k.startswith("model_lag")})
    lags = [r["model_fit_lag_env_steps"] for r in rows if r.get("model_fit_lag_env_steps") is not None]
    if lags:
        out["model_fit_lag_env_steps_mean"], out["model_fit_lag_env_steps_max"] = float(np.mean(lags)), max(lags)
    if last.get("model_fits") is not None:
        out["model_fits"] = last["model_fits"]
    return out


def local_and_ray(base: dict, tmp: Path, after: int, workers: tuple[int, ...] = (2,)) -> dict:
    """Rates after env step `after` of the local runtime and of the Ray runtime with each number of
    env workers ("ray" is the first; "ray_<n>_workers" every one)."""
    LocalRuntime(RunConfig.from_flat(base), tmp / "local").run()
    out = {"local": window_rates(tmp / "local", after)}
    for n in workers:
        RayRuntime(RunConfig.from_flat({**base, "runtime": "ray", "num_workers": n}), tmp / f"ray{n}").run()
        out[f"ray_{n}_workers"] = window_rates(tmp / f"ray{n}", after)
    out["ray"] = out[f"ray_{workers[0]}_workers"]
    return out


def runtime_rates(steps: int, tiny: bool = False) -> dict:
    base = {**HALFCHEETAH, "total_steps": steps, "warmup_steps": 1000, "eval_interval": 10 * steps, "eval_episodes": 1,
            "eval_max_episode_steps": 10, "log_interval": 256, "checkpoint_interval": 10 * steps, "progress": False}
    if tiny:
        base.update(TINY_RUN)
    with tempfile.TemporaryDirectory() as tmp:
        return local_and_ray(base, Path(tmp), 160 if tiny else 1500)


def paint_rates(steps: int, workers: tuple[int, ...] = (2,)) -> dict:
    base = {**_preset(PAINT_PRESET), "total_steps": steps, "warmup_steps": 1000,
            "eval_interval": 10 * steps, "eval_episodes": 2, "log_interval": 128, "checkpoint_interval": 10 * steps, "progress": False}
    with tempfile.TemporaryDirectory() as tmp:
        return local_and_ray(base, Path(tmp), 1200, workers)


# --tiny: runs of a few hundred env steps with small networks (the smoke test; no figure comes from it).
TINY_RUN = {"num_envs": 4, "warmup_steps": 64, "batch_size": 32, "hidden_sizes": [32, 32], "model_hidden": 32, "log_interval": 32,
            "buffer_size": 5000}


# --mbpo-model original: the original MBPO's model side (a fit every 250 env steps to early
# stopping, 100K rollout start states) with the cut's 2 SAC updates per env step.
ORIGINAL_MODEL_SIDE = {"model_train_every": 250, "model_max_epochs": None, "rollout_batch_size": 100_000}


def mbpo_rates(steps: int, algo: str, model_side: dict) -> dict:
    """MBPO on the CPU cut (with `model_side` changed), local against Ray with one env worker (one env, as the original)."""
    base = {**_preset(MBPO_PRESET), **model_side, "algo": algo, "total_steps": steps, "eval_interval": 10 * steps, "eval_episodes": 1,
            "log_interval": 250, "checkpoint_interval": 10 * steps, "progress": False}
    with tempfile.TemporaryDirectory() as tmp:
        return local_and_ray(base, Path(tmp), base["warmup_steps"] + 500, (1,))


def _preset(path: str) -> dict:
    import yaml
    from afterstate_rl.run.config import flatten_yaml

    return flatten_yaml(yaml.safe_load(Path(path).read_text()), path)


def _fractions(r: dict) -> str:
    keys = sorted(k for k in r if k.endswith("_fraction"))
    return ", ".join(f"{k.removesuffix('_fraction')} {r[k]:.2f}" for k in keys if r[k] is not None)


@contextmanager
def ray_started(num_cpus: int, num_gpus: float = 0):
    """Ray on this machine with `num_cpus` logical CPUs (and `num_gpus`), or the instance already up
    (a test's); only one started here is shut down."""
    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=num_cpus, num_gpus=num_gpus, include_dashboard=False)
    try:
        yield
    finally:
        if started:
            ray.shutdown()


def main(argv: list[str] | None = None) -> dict:
    parser = harness_parser(__doc__)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--paint", action="store_true", help="only the PaintGym runtimes (4.)")
    parser.add_argument("--paint-workers", type=int, nargs="+", default=[2], metavar="N",
                        help="with --paint: the Ray runtime with each of these numbers of env workers")
    parser.add_argument("--replay", action="store_true", help="only the replay insert/sample rates (1.)")
    parser.add_argument("--mbpo", action="store_true", help="only MBPO's runtimes (5.)")
    parser.add_argument("--algo", default="mbpo", choices=["mbpo", "mbpo-as"], help="with --mbpo: which of the two")
    parser.add_argument("--mbpo-model", default="cut", choices=["cut", "original"],
                        help="with --mbpo: the preset's model side, or the original's (a fit every 250 steps to early stopping, 100K rollouts)")
    args = parse(parser, argv, __spec__.name)
    if args.tiny and (args.mbpo or args.paint):
        parser.error("--tiny runs the default measurements (replay, collection, runtimes) only")
    if args.mbpo:
        torch.set_num_threads(1)
        steps = args.steps if args.steps != parser.get_default("steps") else 9000
        model_side = ORIGINAL_MODEL_SIDE if args.mbpo_model == "original" else {}
        with ray_started(2):
            result = {"preset": MBPO_PRESET, "algo": args.algo, "steps": steps, "model_side": model_side,
                      "mbpo": mbpo_rates(steps, args.algo, model_side)}
        local, remote = result["mbpo"]["local"], result["mbpo"]["ray"]
        print(f"{args.algo} local: {local['env_steps_per_s']:.1f} env steps/s, {local['updates_per_s']:.1f} policy updates/s")
        print(f"{args.algo} ray, 1 env worker: {remote['env_steps_per_s']:.1f} env steps/s "
              f"({remote['env_steps_per_s'] / local['env_steps_per_s']:.2f}x local), {remote['updates_per_s']:.1f} policy updates/s "
              f"({remote['updates_per_s'] / local['updates_per_s']:.2f}x); fit lag mean {remote.get('model_fit_lag_env_steps_mean')} "
              f"max {remote.get('model_fit_lag_env_steps_max')} env steps; actors: {_fractions(remote)}")
        return finish(args, result)
    torch.set_num_threads(1)
    # Logical CPUs: env workers and the replay take 0.25 each, the two learners 0.5 each (ray_runtime).
    # Past 2 workers this oversubscribes the 2 cores of this machine, which is what it measures.
    logical_cpus = max(2, int(np.ceil(0.25 * (max(args.paint_workers) + 1) + 1.0))) if args.paint else 2
    with ray_started(logical_cpus):
        results = measure(args)
    if args.paint:
        local = results["paint"]["local"]
        print(f"PaintGym local: {local['env_steps_per_s']:.1f} env steps/s, {local['updates_per_s']:.2f} policy updates/s")
        for n in args.paint_workers:
            remote = results["paint"][f"ray_{n}_workers"]
            print(f"PaintGym ray, {n} env workers: {remote['env_steps_per_s']:.1f} env steps/s "
                  f"({remote['env_steps_per_s'] / local['env_steps_per_s']:.2f}x local), {remote['updates_per_s']:.2f} policy "
                  f"updates/s ({remote['updates_per_s'] / local['updates_per_s']:.2f}x); ray actors: {_fractions(remote)}")
    if not args.paint:
        for name, r in results["replay"].items():
            print(f"replay {name} (chunks of {r['chunk']}): insert ray {r['ray_insert']:,.0f}/s (without its log "
                  f"{r['ray_insert_no_log']:,.0f}/s) vs in-process {r['local_insert']:,.0f}/s; "
                  f"sample ray {r['ray_sample']:,.0f}/s vs in-process {r['local_sample']:,.0f}/s")
    if not args.paint and not args.replay:
        c = results["collection"]
        raw = c["raw_env_steps_per_s"]
        print(f"collection: raw vector env {raw:,.0f} env steps/s; local collector {c['local_collector_env_steps_per_s']:,.0f} "
              f"({c['local_collector_env_steps_per_s'] / raw:.2f}x); 2 env workers alone {c['env_workers']['env_steps_per_s']:,.0f} "
              f"({c['env_workers']['env_steps_per_s'] / raw:.2f}x; busy {c['env_workers']['busy_fraction']}, "
              f"blocked {c['env_workers']['blocked_fraction']})")
        rt = results["runtimes"]
        print(f"local: {rt['local']['env_steps_per_s']:.1f} env steps/s, {rt['local']['updates_per_s']:.1f} policy updates/s")
        print(f"ray (limiter 1 update/step): {rt['ray']['env_steps_per_s']:.1f} env steps/s, {rt['ray']['updates_per_s']:.1f} policy "
              f"updates/s ({rt['ray']['updates_per_s'] / rt['local']['updates_per_s']:.2f}x local); actors: {_fractions(rt['ray'])}; "
              f"model lag mean {rt['ray'].get('model_lag_mean')}, max {rt['ray'].get('model_lag_max')}")
    return finish(args, results)


def measure(args) -> dict:
    """What the flags ask for, on the Ray instance up now."""
    results: dict = {"tiny": args.tiny}
    if args.paint:
        results["paint"] = paint_rates(args.steps, tuple(args.paint_workers))
        return results
    paint = {"env": "afterstate_rl/PaintGym-v0", "canvas_size": 32 if args.tiny else 64, "num_envs": 16, "buffer_size": 50_000}
    sizes = {"calls": 3, "rounds": 1, "batch": 8, "batches": 2} if args.tiny else {"calls": 200, "rounds": 3}
    results["replay"] = {"humanoid": replay_rates({"env": "Humanoid-v5", "num_envs": 8, "buffer_size": 200_000}, 4 if args.tiny else 125, **sizes),
                         "paint64": replay_rates(paint, 2 if args.tiny else 16, **sizes)}
    if not args.replay:
        results["collection"] = {**collection_rates(10 if args.tiny else 300), "env_workers": env_workers_rate(1.0 if args.tiny else 8.0)}
        results["runtimes"] = runtime_rates(400 if args.tiny else args.steps, args.tiny)
    return results


if __name__ == "__main__":
    main()
