"""A sizing model of a PaintGym run on the Ray runtime: each component's cost per unit of work,
measured here, and what they predict for a cluster.

Measured, one thread each, at a preset's canvas size (`--preset`, 64² CPU or the paper's 128²):
- env worker: env steps/s of one EnvWorker's collector (its envs and its actor's forward pass),
  for each number of workers (num_envs split over them);
- replay actor: CPU seconds per inserted transition (with and without the write-ahead log), per
  sampled batch, and per batch put into the object store (the sample's return through Ray);
- weight broadcast: bytes of the actor's weights and seconds per publication (one `ray.put` and
  one fetch);
- driver: seconds of one stats round trip to an actor (the driver polls every worker's, the
  replay's and the learners' every POLL_S);
- learners: seconds per policy update and per model update (CPU here, at 128² timed at batch 32
  and scaled by the batch ratio; `--gpu-update-s` gives a
  GPU learner's, e.g. from benchmarks.paint.gpu: "not measured" otherwise).

The model (`predict`): with u = updates_per_step, W env workers, C cores in all,
    env workers supply        W · r_env                      env steps/s
    the learners take at most 1 / (u · (max(t_policy, t_model) + c_prep))   (each its own core or GPU)
    the replay absorbs        S / (c_insert + u · k · c_sample)   (k learners that sample; c_sample
                                                                 with the batch's transfer; S replay
                                                                 actors, `--replay-shards`, a core each)
    the driver keeps up while W · t_poll < POLL_S
    the cores hold            C / (1 / r_env + u · (t_policy + t_model) + c_insert + u · k · c_sample)
                              (CPU learners only; a GPU learner's update costs its driver core ~0)
and the run goes at the smallest of these (the rate limiter ties env steps to updates); that term
is the first bottleneck. `python -m benchmarks.ray.sizing --cluster CPUS_PER_NODE NODES GPUS`
prints the prediction for a cluster from the costs measured here; `--check` runs the Ray runtime
with each number of workers and compares, and `--check-nodes NODES CPUS_PER_NODE` runs them again
on a `ray.cluster_utils` cluster of several small nodes on this machine. `--measure-shards 1 2`
measures the rows/s 1 and 2 replay actors serve one learner here, and what making a batch
writable costs the learner (c_prep: a copy from one actor, a merge of several actors' parts;
added to each update).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.harness import finish, interleaved_medians, parse, parser, rate_of

PRESETS = {"64": "configs/paint-synthetic.yaml", "128": "configs/paint-mnist.yaml"}
POLL_S = 0.5  # the Ray runtime's driver poll period (distributed.ray_runtime.POLL_S)


def _config(preset: str, tiny: bool, overrides: dict[str, Any]) -> Any:
    from afterstate_rl.run import RunConfig
    from afterstate_rl.run.config import read_yaml_config

    flat = {**read_yaml_config(Path(PRESETS[preset])), **overrides}
    if preset == "128":  # the paper's MNIST; the costs do not depend on the images: the synthetic set stands in
        flat.update(dataset="synthetic", data_path=None)
    if tiny:
        flat.update(canvas_size=32, num_envs=4, batch_size=8, hidden_sizes=[32], encoder="small", buffer_size=2000)
    return RunConfig.from_flat(flat)


def measure(preset: str = "64", tiny: bool = False, workers: tuple[int, ...] = (1, 2, 4), overrides: dict | None = None) -> dict[str, Any]:
    """Every component's cost for `preset`'s run; an env worker's rate for each number of
    `workers` (num_envs split over them: fewer lanes each, a smaller batch per actor pass)."""
    import ray

    from afterstate_rl.distributed.actor_common import to_cpu
    from afterstate_rl.distributed.learner_actors import reward_owner
    from afterstate_rl.distributed.weight_store import WeightStore
    from afterstate_rl.replay.buffer import make_replay
    from afterstate_rl.replay.log import ChunkId, LoggedReplay, ReplayLog
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners import configure_torch, make_model_learner, make_policy, make_policy_learner

    configure_torch(1)
    base = _config(preset, tiny, overrides or {})
    algo = base.algo
    kind = task_kind(base.task, 0)
    n, rounds = (2, 2) if tiny else (10, 3)
    # ResNet-18 at 128² on one CPU thread: tens of seconds per chunk, minutes per update at batch
    # 256. Fewer repeats, and the learners timed on a smaller batch and scaled by the batch ratio
    # (a convolution's cost is linear in the batch).
    heavy = base.task.paint.canvas_size >= 128
    env_n, env_rounds = (1, 2) if heavy else (n, rounds)
    learner_batch = min(32, algo.batch_size) if heavy else algo.batch_size
    policy = make_policy(algo, kind.obs_shape, kind.act_dim, kind.spec)

    # env worker: its envs and its actor, as EnvWorker.run collects (chunks of insert_chunk transitions)
    env_rates, lanes_of, random_rates = {}, {}, {}
    for w in workers:
        config = base.replace(runtime="ray", num_workers=w)
        lanes = lanes_of[str(w)] = config.ray_plan.envs_per_worker
        collector = kind.collector(kind.make_vector(lanes, 0), 0)
        steps = max(1, config.ray_plan.insert_chunk // lanes)
        start = time.perf_counter()
        collector.collect(None, steps)  # random actions: the envs alone, without the actor's forward pass
        random_rates[str(w)] = steps * lanes / (time.perf_counter() - start)
        env_rates[str(w)] = interleaved_medians({"env": rate_of(lambda: collector.collect(policy.act, steps), steps * lanes)},
                                                env_n, env_rounds)["env"]["median"]
    rt = config.runtime

    # replay actor: inserts (with and without the log) and samples
    chunk = collector.collect(policy.act, steps)
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        capacity = max(rt.buffer_size // 10, 4 * len(chunk) * (n + 1) * rounds, algo.batch_size * 4)
        plain = LoggedReplay(make_replay(kind.storage(lanes), capacity))
        logged = LoggedReplay(make_replay(kind.storage(lanes), capacity), log=ReplayLog(Path(tmp) / "log"))
        seq = {"plain": 0, "logged": 0}

        def insert(name: str, replay: Any) -> None:
            replay.insert(ChunkId(0, 0, seq[name]), chunk)
            seq[name] += 1

        inserts = interleaved_medians({"plain": rate_of(lambda: insert("plain", plain), len(chunk)),
                                       "logged": rate_of(lambda: insert("logged", logged), len(chunk))}, n, rounds)
        logged.log.close()
        rng = np.random.default_rng(0)
        k = config.ray.sample_batches
        sample = interleaved_medians({"sample": rate_of(lambda: plain.buffer.sample(algo.batch_size, rng, k), k)}, n, rounds)
        stacked = plain.buffer.sample(algo.batch_size, rng, k)  # what one sample call returns through Ray
        results["replay"] = {"insert_s_per_transition": 1 / inserts["plain"]["median"],
                             "insert_s_per_transition_logged": 1 / inserts["logged"]["median"],
                             "sample_s_per_batch": 1 / sample["sample"]["median"], "batch_size": algo.batch_size}

        # learners: one update each on a sampled batch
        policy_learner = make_policy_learner(algo, kind.obs_shape, kind.act_dim, kind.spec)
        model_learner = make_model_learner(algo, kind.obs_shape, kind.act_dim, kind.spec)
        batch = plain.buffer.sample(learner_batch, rng).to("cpu")  # as learners take it: tensors
        # PaintGym's WGAN: its owner (reward_owner: the model learner where there is one) relabels
        # and steps the discriminator; a policy learner that does not own it only relabels.
        reward = kind.learned_reward()
        owner = reward_owner(base) if reward is not None else None

        def step(role: str, learner: Any) -> Any:
            if owner == role:
                return lambda: reward.train_with(learner.update, batch)
            if reward is not None:
                return lambda: learner.update(reward.relabel(batch))
            return lambda: learner.update(batch)

        contenders = {"policy": rate_of(step("policy", policy_learner))}
        if model_learner is not None:
            contenders["model"] = rate_of(step("model", model_learner))
        updates = interleaved_medians(contenders, 1 if heavy else max(1, n // 2), 1 if heavy else rounds, warmup=1)
        scale = algo.batch_size / learner_batch
        results["learners"] = {**{f"{role}_update_s": scale / r["median"] for role, r in updates.items()},
                               "measured_batch_size": learner_batch, "scaled_to_batch_size": algo.batch_size}

    # weight broadcast and the driver's poll: through Ray, in this process and one actor
    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=2, include_dashboard=False)
    try:
        weights = to_cpu(policy.actor.state_dict())
        nbytes = sum(t.numel() * t.element_size() for t in weights.values())
        publish = interleaved_medians({"publish": rate_of(lambda: ray.get(ray.put(weights)))}, n, rounds, warmup=1)
        # A sampled stack leaves the replay actor as a Ray return value: its serialisation into the
        # object store is the replay's CPU, the learner reads it without a copy.
        transfer = interleaved_medians({"transfer": rate_of(lambda: ray.get(ray.put(stacked)), k)}, n, rounds, warmup=1)
        results["replay"]["transfer_s_per_batch"] = 1 / transfer["transfer"]["median"]
        arrays = [stacked.obs, stacked.action, stacked.reward, stacked.next_obs, stacked.terminated, *stacked.extras.values()]
        results["replay"]["bytes_per_batch"] = sum(a.nbytes for a in arrays) // k
        store = WeightStore.remote()
        poll = interleaved_medians({"poll": rate_of(lambda: ray.get(store.stats.remote()))}, n * 5, rounds, warmup=2)
        ray.kill(store)
    finally:
        if started:
            ray.shutdown()
    results["broadcast"] = {"actor_bytes": nbytes, "publish_s": 1 / publish["publish"]["median"], "publish_every": config.ray.publish_every}
    results["driver"] = {"poll_s_per_actor": 1 / poll["poll"]["median"], "poll_period_s": POLL_S}
    results["env_worker"] = {"env_steps_per_s": env_rates, "lanes": lanes_of, "random_actions_env_steps_per_s": random_rates}
    results["run"] = {"preset": PRESETS[preset], "canvas_size": config.task.paint.canvas_size, "strokes_per_step": config.task.paint.strokes_per_step,
                      "updates_per_step": rt.updates_per_step, "batch_size": algo.batch_size, "encoder": algo.encoder,
                      "learners_sampling": 2 if model_learner is not None else 1, "reward": config.task.paint.reward}
    return results


def measure_shards(preset: str, shard_counts: tuple[int, ...], seconds: float, tiny: bool, overrides: dict) -> dict[str, Any]:
    """What 1, 2, ... replay actors (ReplayActors filled with collected chunks, no rate limiter)
    serve one learner, a ReplayClient keeping two sample calls in flight:
    - `served_rows_per_s`: the calls answered, the learner taking nothing out (the actors' side);
    - `drawn_rows_per_s`: each batch taken as a learner takes it, made writable for its `to`
      (a copy of one actor's read-only batch; for several, their merge);
    and, in this process, a batch's copy and its merge from two parts (`copy_s_per_batch`,
    `merge_s_per_batch`: the learner's, per batch). The actors and the learner share this
    machine's cores."""
    import ray

    from afterstate_rl.distributed.replay_actor import ReplayActor
    from afterstate_rl.distributed.replay_shards import ReplayClient, interleave, shard_counts as counts_of
    from afterstate_rl.envs import task_kind
    from afterstate_rl.learners.batch import FIELDS
    from afterstate_rl.replay.buffer import make_replay

    base = _config(preset, tiny, overrides)
    batch, k = base.algo.batch_size, base.ray.sample_batches
    kind = task_kind(base.task, 0)
    out: dict[str, Any] = {"batch_size": batch, "sample_batches": k}
    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=max(2, max(shard_counts) + 1), include_dashboard=False)

    def pipelined(client: Any, take: bool) -> float:
        """Rows/s over `seconds` / 3, two calls in flight; `take`: fetch and make each batch writable."""
        def done(pending: Any) -> None:
            if take:
                got = client.result(pending)
                for f in FIELDS:
                    np.require(getattr(got, f), requirements="CW")
            else:
                client.ready(pending, timeout=60.0)

        inflight = [client.request("policy", batch, k) for _ in range(2)]
        done(inflight.pop(0))
        inflight.append(client.request("policy", batch, k))
        calls, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds / 3:
            done(inflight.pop(0))
            inflight.append(client.request("policy", batch, k))
            calls += 1
        elapsed = time.perf_counter() - start
        done(inflight.pop(0))
        return calls * k * batch / elapsed

    try:
        clients, tmp = {}, tempfile.TemporaryDirectory()
        for n in shard_counts:  # every count's actors at once, so that the rounds below interleave them
            config = base.replace(runtime="ray", num_workers=n, replay_shards=n, rate_limiter=False, warmup_steps=batch,
                                  buffer_size=max(4 * batch, 512) * n)
            lanes = config.ray_plan.envs_per_worker
            collector = kind.collector(kind.make_vector(lanes, 0), 0)
            chunks = [collector.collect(None, max(1, config.ray_plan.insert_chunk // lanes)) for _ in range(2)]
            actors = [ReplayActor.remote(config.replace(replay_log=False), ("policy",), f"{tmp.name}/{n}", i) for i in range(n)]
            for i, actor in enumerate(actors):
                for seq in range(max(2, -(-2 * batch // len(chunks[0])))):  # at least two batches' rows each
                    ray.get(actor.insert.remote(chunks[seq % 2], (i, 0, seq)))
            clients[n] = ReplayClient(actors, seed=0)
            clients[n].result(clients[n].request("policy", batch, 1))  # the shards' sizes, for the split
        rounds: dict[int, dict[str, list[float]]] = {n: {"served": [], "drawn": []} for n in shard_counts}
        for _ in range(3):  # interleaved rounds, medians: the machine's other load moves between them
            for n, client in clients.items():
                rounds[n]["served"].append(pipelined(client, take=False))
                rounds[n]["drawn"].append(pipelined(client, take=True))
        for n, got in rounds.items():
            served, drawn = float(np.median(got["served"])), float(np.median(got["drawn"]))
            out[str(n)] = {"served_rows_per_s": served, "drawn_rows_per_s": drawn, "served_batches_per_s": served / batch,
                           "drawn_batches_per_s": drawn / batch, "rounds": got}
            print(f"{n} replay actor(s): {served / batch:.1f} batches of {batch}/s served, {drawn / batch:.1f} taken by one learner "
                  f"(medians of 3 rounds)", flush=True)
        for client in clients.values():
            for actor in client.shards:
                ray.kill(actor, no_restart=True)
        tmp.cleanup()
        # A batch's copy (one actor's) and merge (two actors' parts), in this process.
        replay = make_replay(kind.storage(lanes), 4 * batch)
        for chunk in chunks * max(1, -(-2 * batch // len(chunks[0]))):
            replay.add(chunk)
        rng = np.random.default_rng(0)
        counts = counts_of([1, 1], batch, k, rng)
        parts = [replay.sample(int(rows), rng, 1).unstack()[0] for rows in counts.sum(axis=0)]
        whole = replay.sample(batch, rng, k)
        for f in FIELDS:
            getattr(whole, f).flags.writeable = False  # as Ray hands it over

        def copy() -> None:
            for f in FIELDS:
                np.require(getattr(whole, f), requirements="CW")

        prepared = interleaved_medians({"copy": rate_of(copy, k), "merge": rate_of(lambda: interleave(parts, counts, rng), k)}, 5, 3)
        out["copy_s_per_batch"] = 1 / prepared["copy"]["median"]
        out["merge_s_per_batch"] = 1 / prepared["merge"]["median"]
    finally:
        if started:
            ray.shutdown()
    return out


def _prepare_s(costs: dict[str, Any], shards: int) -> float:
    """A learner's seconds to make one sampled batch writable: a copy from one replay actor, a merge from several."""
    return costs["replay"].get("copy_s_per_batch" if shards == 1 else "merge_s_per_batch", 0.0)


def _driver_workers(costs: dict[str, Any]) -> float:
    """The env workers the driver polls within its period, besides the replay, the store and two learners."""
    return costs["driver"]["poll_period_s"] / costs["driver"]["poll_s_per_actor"] - 4


def predict(costs: dict[str, Any], workers: int, cores: float, gpu_update_s: float | None = None,
            replay_log: bool = True, shards: int = 1) -> dict[str, Any]:
    """Env steps/s and updates/s the costs predict for `workers` env workers on `cores` cores in
    all, and the first bottleneck. `gpu_update_s`: one GPU learner update (then the learners'
    CPU costs drop out of the core budget). `shards`: replay actors (ray.replay_shards), each
    taking its share of the inserts and of every batch's rows on a core of its own. A learner
    makes each batch writable before its update: a copy of one actor's (`copy_s_per_batch`), a
    merge of several actors' parts (`merge_s_per_batch`); both measured with --measure-shards,
    0 where not."""
    u = costs["run"]["updates_per_step"]
    k = costs["run"]["learners_sampling"]
    learners = costs["learners"]
    t_policy = gpu_update_s if gpu_update_s is not None else learners["policy_update_s"]
    t_model = gpu_update_s if gpu_update_s is not None else learners.get("model_update_s", 0.0)
    replay = costs["replay"]
    c_insert = replay["insert_s_per_transition_logged" if replay_log else "insert_s_per_transition"]
    c_sample = replay["sample_s_per_batch"] + replay.get("transfer_s_per_batch", 0.0)
    c_prep = _prepare_s(costs, shards)
    rates = costs["env_worker"]["env_steps_per_s"]
    r_env = rates[str(workers)] if str(workers) in rates else min(rates.values())  # a number not measured: the fewest lanes
    per_step_cpu = 1 / r_env + c_insert + u * k * (c_sample + c_prep) + (0.0 if gpu_update_s is not None else u * (t_policy + t_model))
    bounds = {
        "env workers": workers * r_env,
        "learners": 1 / (u * (max(t_policy, t_model) + c_prep)),
        "replay actor": shards / (c_insert + u * k * c_sample),
        "cores": cores / per_step_cpu,
    }
    driver_workers = _driver_workers(costs)
    if workers > driver_workers:
        bounds["driver"] = driver_workers / workers * min(bounds.values())
    first = min(bounds, key=bounds.get)
    rate = bounds[first]
    return {"workers": workers, "cores": cores, "replay_shards": shards, "env_steps_per_s": rate, "updates_per_s": rate * u, "bottleneck": first,
            "bounds": bounds, "workers_to_feed_learners": math.ceil(bounds["learners"] / r_env)}


def gpu_learner_plan(costs: dict[str, Any], gpu_update_s: float, shards: int = 1) -> dict[str, Any]:
    """A run with one GPU learner whose update takes `gpu_update_s` seconds and as many CPU env
    workers as it can use: the env steps/s the learner takes (1 / (u · t)); what the run gets,
    the smallest of that and the replay actor's and the driver's bounds (`limit`), with the
    next limit behind it and its headroom; the fewest CPU env workers that supply that rate (the
    measured worker counts first; past them, at the rate of the fewest lanes measured); their
    cores with the replay actor's; and the weight broadcast's bytes/s to every worker. `shards`:
    replay actors, as `predict`'s (the learner's copy or merge of a batch counts in its update)."""
    u = costs["run"]["updates_per_step"]
    rates = {int(w): r for w, r in costs["env_worker"]["env_steps_per_s"].items()}
    learner = 1 / (u * (gpu_update_s + _prepare_s(costs, shards)))
    replay_bound = predict(costs, max(rates), cores=math.inf, gpu_update_s=gpu_update_s, shards=shards)["bounds"]["replay actor"]
    limits = {"learner": learner, "replay actor": replay_bound}
    rate = min(limits.values())

    def workers_for(rate: float) -> tuple[int, bool]:
        fed = [w for w in sorted(rates) if w * rates[w] >= rate]
        return (fed[0], True) if fed else (max(max(rates), math.ceil(rate / rates[max(rates)])), False)

    workers, measured = workers_for(rate)
    limits["driver"] = max(0.0, _driver_workers(costs)) * rates[max(rates)]  # the most workers it polls in time, at their rate
    if limits["driver"] < rate:
        rate = limits["driver"]
        workers, measured = workers_for(rate)
    ranked = sorted(limits, key=limits.get)
    limit, then = ranked[0], ranked[1]
    replay = costs["replay"]
    replay_cpu = rate * (replay["insert_s_per_transition_logged"] + u * costs["run"]["learners_sampling"]
                         * (replay["sample_s_per_batch"] + replay.get("transfer_s_per_batch", 0.0)))
    broadcast = costs["broadcast"]
    return {"gpu_update_s": gpu_update_s, "replay_shards": shards, "learner_takes_env_steps_per_s": learner, "env_steps_per_s": rate, "updates_per_s": rate * u,
            "limit": limit, "then": then, "headroom": limits[then] / rate, "limits": limits,
            "env_workers": workers, "measured_workers": measured, "cores": workers + replay_cpu, "replay_cpu": replay_cpu,
            "broadcast_bytes_per_s": broadcast["actor_bytes"] * workers * rate * u / broadcast["publish_every"]}


def _check_run(preset: str, tiny: bool, overrides: dict, steps: int) -> dict[str, Any]:
    """The flat config of a check's run: `steps` env steps, a third of them (at most 1,000) warm-up,
    no evaluation or checkpoint inside the run."""
    return {**_config(preset, tiny, overrides).to_flat(), "total_steps": steps, "warmup_steps": min(1000, steps // 3),
            "eval_interval": 10 * steps, "eval_episodes": 2, "log_interval": max(32, steps // 20), "checkpoint_interval": 10 * steps,
            "progress": False, "runtime": "local"}


def measured_rates(preset: str, workers: tuple[int, ...], steps: int, tiny: bool, overrides: dict, shards: int = 1) -> dict[str, Any]:
    """The Ray runtime's rates with each number of env workers (benchmarks.ray.throughput's runs);
    with `shards` > 1, also with that many replay actors for each count of at least as many
    workers ("ray_<n>_workers_<shards>_shards")."""
    from afterstate_rl.distributed.ray_runtime import RayRuntime
    from afterstate_rl.run import RunConfig
    from benchmarks.ray.throughput import local_and_ray, window_rates

    base = {k: v for k, v in _check_run(preset, tiny, overrides, steps).items() if k not in _ray_only()}
    import ray

    # Logical CPUs: env workers and the replay take 0.25 each, the two learners 0.5 each; past 2
    # workers this oversubscribes the machine's cores, which is what it measures.
    ray.init(address="local", num_cpus=max(2, math.ceil(0.25 * (max(workers) + shards) + 1.0)), include_dashboard=False)
    after = min(1000, steps // 3) + max(32, steps // 10)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = local_and_ray(base, Path(tmp), after, workers)
            for n in (w for w in workers if shards > 1 and w >= shards):
                run = Path(tmp) / f"ray{n}_{shards}shards"
                RayRuntime(RunConfig.from_flat({**base, "runtime": "ray", "num_workers": n, "replay_shards": shards}), run).run()
                out[f"ray_{n}_workers_{shards}_shards"] = window_rates(run, after)
            return out
    finally:
        ray.shutdown()


def measured_on_nodes(preset: str, workers: tuple[int, ...], steps: int, tiny: bool, overrides: dict, nodes: int,
                      cpus_per_node: int) -> dict[str, Any]:
    """The Ray runtime's rates with each number of env workers on a `ray.cluster_utils` cluster of
    `nodes` small nodes on this machine, `cpus_per_node` logical CPUs each: the driver's node holds
    the replay and the weight store, and the env workers spread over the nodes. The cores are this
    machine's as on one node; what the several nodes add is the placement and the transfers
    between the nodes' object stores, which the model does not count."""
    import ray
    from ray.cluster_utils import Cluster

    from afterstate_rl.distributed.ray_runtime import RayRuntime
    from afterstate_rl.run import RunConfig
    from benchmarks.ray.throughput import window_rates

    after = min(1000, steps // 3) + max(32, steps // 10)
    base = {**_check_run(preset, tiny, overrides, steps), "runtime": "ray"}
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": cpus_per_node, "include_dashboard": False})
    try:
        for _ in range(nodes - 1):
            cluster.add_node(num_cpus=cpus_per_node)
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, include_dashboard=False)
        out: dict[str, Any] = {"nodes": nodes, "cpus_per_node": cpus_per_node}
        with tempfile.TemporaryDirectory() as tmp:
            for n in workers:
                run = Path(tmp) / f"nodes{n}"
                RayRuntime(RunConfig.from_flat({**base, "num_workers": n}), run).run()
                placed = [e for e in map(json.loads, (run / "events.jsonl").read_text().splitlines()) if e["event"] == "actors placed"]
                out[f"ray_{n}_workers"] = {**window_rates(run, after), "placed": {k: placed[0][k] for k in ("worker_nodes", "learners")}}
        return out
    finally:
        ray.shutdown()
        cluster.shutdown()


def _ray_only() -> tuple[str, ...]:
    from afterstate_rl.run.config import RAY_ONLY_KEYS

    return RAY_ONLY_KEYS


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = parser(__doc__, json_default="benchmarks/results/ray_sizing.json")
    p.add_argument("--preset", choices=sorted(PRESETS), default="64", help="canvas size: 64 (paint-synthetic) or 128 (paint-mnist)")
    p.add_argument("--reward", choices=["l2", "wgan"], default="l2")
    p.add_argument("--num-envs", type=int, help="envs in all, split over the env workers (default: the preset's; Learning to Paint: 96)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4], help="env workers to predict (and measure) for")
    p.add_argument("--check", action="store_true", help="also run the Ray runtime with each --workers and compare")
    p.add_argument("--steps", type=int, default=2400, help="with --check: env steps of each run")
    p.add_argument("--cluster", type=float, nargs=3, metavar=("CPUS_PER_NODE", "NODES", "GPUS"),
                   help="predict for this cluster instead of this machine")
    p.add_argument("--gpu-update-s", type=float, nargs="+",
                   help="seconds per GPU learner update, one or several (default: not measured: CPU learners); with several, the "
                        "plan of one GPU learner for each")
    p.add_argument("--costs", type=Path, help="predict from the costs of an earlier result file instead of measuring them")
    p.add_argument("--replay-shards", type=int, nargs="+", default=[1],
                   help="replay actors (ray.replay_shards) to predict and plan for, one or several")
    p.add_argument("--measure-shards", type=int, nargs="+", metavar="N",
                   help="also measure the rows/s one learner draws from N replay actors here, and a batch's merge")
    p.add_argument("--shard-seconds", type=float, default=20.0, help="with --measure-shards: seconds of sampling for each N")
    p.add_argument("--check-shards", type=int, default=1, metavar="N",
                   help="with --check: also run each --workers count of at least N with N replay actors, and compare")
    p.add_argument("--check-nodes", type=int, nargs=2, metavar=("NODES", "CPUS_PER_NODE"),
                   help="with --check: also run on a ray.cluster_utils cluster of NODES nodes of CPUS_PER_NODE logical CPUs")
    args = parse(p, argv, "benchmarks.ray.sizing")
    overrides = {"reward": args.reward} if args.reward != "l2" else {}
    if args.num_envs is not None:
        overrides["num_envs"] = args.num_envs
    costs = json.loads(args.costs.read_text())["costs"] if args.costs else measure(args.preset, args.tiny, tuple(args.workers), overrides)
    shard_rates = None
    if args.measure_shards:
        shard_rates = measure_shards(args.preset, tuple(args.measure_shards), 2.0 if args.tiny else args.shard_seconds, args.tiny, overrides)
        costs = {**costs, "replay": {**costs["replay"], **{key: shard_rates[key] for key in ("copy_s_per_batch", "merge_s_per_batch")}}}
    cores = args.cluster[0] * args.cluster[1] if args.cluster else float(len(os.sched_getaffinity(0)))
    gpus = args.gpu_update_s if (args.gpu_update_s and (args.cluster is None or args.cluster[2] > 0)) else []
    gpu = gpus[0] if len(gpus) == 1 else None
    predictions = {str(w): predict(costs, w, cores, gpu) for w in args.workers}
    results: dict[str, Any] = {"tiny": args.tiny, "costs": costs, "costs_from": str(args.costs) if args.costs else "measured",
                               "cores": cores, "gpu_update_s": gpus or "not measured", "predicted": predictions}
    if shard_rates is not None:
        results["replay_shards_measured"] = shard_rates
    for w, pr in predictions.items():
        print(f"{w} env workers on {cores:g} cores: {pr['env_steps_per_s']:.1f} env steps/s, {pr['updates_per_s']:.2f} updates/s "
              f"predicted; first bottleneck: {pr['bottleneck']}")
    if len(gpus) > 1:
        results["gpu_learner_plans"] = [gpu_learner_plan(costs, t, n) for n in args.replay_shards for t in gpus]
        print("| replay actors | GPU update (s, assumed) | the learner takes (env steps/s) | the run gets | limited by | CPU env workers "
              "| cores | then | its headroom | broadcast |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for plan in results["gpu_learner_plans"]:
            print(f"| {plan['replay_shards']} | {plan['gpu_update_s']:g} | {plan['learner_takes_env_steps_per_s']:.0f} | {plan['env_steps_per_s']:.0f} | {plan['limit']} "
                  f"| {plan['env_workers']}{'' if plan['measured_workers'] else ' (extrapolated)'} | {plan['cores']:.1f} | {plan['then']} "
                  f"| {plan['headroom']:.1f}× | {plan['broadcast_bytes_per_s'] / 1e6:.0f} MB/s |")
    if args.check:
        measured = measured_rates(args.preset, tuple(args.workers), args.steps if not args.tiny else 480, args.tiny, overrides,
                                  args.check_shards)
        results["measured"] = measured
        for w in args.workers:
            got, want = measured[f"ray_{w}_workers"]["env_steps_per_s"], predictions[str(w)]["env_steps_per_s"]
            results["predicted"][str(w)]["measured_env_steps_per_s"] = got
            results["predicted"][str(w)]["error"] = want / got - 1
            print(f"{w} env workers: measured {got:.1f} env steps/s, predicted {want:.1f} ({want / got - 1:+.0%})")
            key = f"ray_{w}_workers_{args.check_shards}_shards"
            if key in measured:
                sharded = predict(costs, w, cores, gpu, shards=args.check_shards)
                got = measured[key]["env_steps_per_s"]
                results["predicted"][f"{w}_workers_{args.check_shards}_shards"] = {**sharded, "measured_env_steps_per_s": got,
                                                                                  "error": sharded["env_steps_per_s"] / got - 1}
                print(f"{w} env workers, {args.check_shards} replay actors: measured {got:.1f} env steps/s, predicted "
                      f"{sharded['env_steps_per_s']:.1f} ({sharded['env_steps_per_s'] / got - 1:+.0%})")
    if args.check and args.check_nodes:
        nodes, cpus = args.check_nodes
        on_nodes = measured_on_nodes(args.preset, tuple(args.workers), args.steps if not args.tiny else 480, args.tiny, overrides,
                                     nodes, cpus)
        results["measured_on_nodes"] = on_nodes
        for w in args.workers:
            got, want = on_nodes[f"ray_{w}_workers"]["env_steps_per_s"], predictions[str(w)]["env_steps_per_s"]
            on_nodes[f"ray_{w}_workers"]["error"] = want / got - 1
            print(f"{w} env workers on {nodes} nodes: measured {got:.1f} env steps/s, predicted {want:.1f} ({want / got - 1:+.0%}); "
                  f"workers on nodes {on_nodes[f'ray_{w}_workers']['placed']['worker_nodes']}")
    return finish(args, results)


if __name__ == "__main__":
    main()
