"""Fault injection on the Ray runtime: kill each piece by its pid, and check what the run lost.

On a 2-node `ray.cluster_utils.Cluster` (1 CPU each) with a relative run folder, AS-SAC on
Pendulum-v1: each of an env worker, the replay actor, the model learner, the policy learner
(SIGKILL, in-process runtime) and the driver (SIGKILL of a CLI process, then `--resume`) is killed
once before the first scheduled checkpoint and once right after a resume. Every case records:
whether the run finished, transitions lost, learner updates lost, duplicate transitions in the
final replay, and whether a counter of the metrics ever went back.

Two more targets, not killed by pid: "second driver" starts a second CLI driver on the folder of
a run that trains (`train --run-dir` and `--resume`, the run started by `train` or by `--resume`)
and records whether it was refused and whether the first run finished; "node" removes the node
that holds the env workers (their custom resource exists nowhere else) and records how long the
run took to stop, whether a final checkpoint was written and the one-line message.

    python -m benchmarks.ray.faults --json benchmarks/results/faults.json
    python -m benchmarks.ray.faults --targets "second driver" node --json benchmarks/results/faults_drivers_nodes.json
    python -m benchmarks.ray.faults --tiny --json /tmp/f.json   # the smoke test: the replay killed once
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
from afterstate_rl.run import RunConfig
from afterstate_rl.run.checkpoint import list_checkpoints
from afterstate_rl.replay.buffer import ReplayBuffer

from benchmarks.harness import finish, parse, parser

BASE = {"algo": "as-sac", "runtime": "ray", "num_envs": 2, "num_workers": 2, "chunk_size": 32, "sample_batches": 2,
        "publish_every": 20, "warmup_steps": 200, "batch_size": 64, "hidden_sizes": [64, 64], "model_hidden": 64,
        "eval_episodes": 2, "eval_max_episode_steps": 50, "eval_interval": 1000, "log_interval": 100,
        "checkpoint_interval": 10_000, "buffer_size": 20_000, "progress": False}
FIRST, TOTAL = 800, 1600
TARGETS = ("env worker", "replay", "model learner", "policy learner", "driver", "second driver", "node")


def events(run: Path) -> list[dict]:
    path = run / "events.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def metrics(run: Path) -> list[dict]:
    return pq.read_table(run / "metrics.parquet").to_pylist()


def sets(flat: dict) -> list[str]:
    return [a for k, v in flat.items() for a in ("--set", f"{k}={','.join(map(str, v)) if isinstance(v, list) else v}")]


def wait_until(condition, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError
        time.sleep(0.05)


def outcome(run: Path, total: int) -> dict:
    rows = metrics(run)
    went_back = [k for k in ("env_step", "replay_size", "policy_updates", "model_updates")
                 if [r[k] for r in rows if r.get(k) is not None] != sorted(r[k] for r in rows if r.get(k) is not None)]
    buffer = ReplayBuffer.load(list_checkpoints(run)[-1] / "replay.arrow")
    held = buffer.contents()
    stored = [tuple(o) + tuple(a) for o, a in zip(held["obs"].tolist(), held["action"].tolist())]
    return {"finished": rows[-1]["env_step"] >= total, "env_step": rows[-1]["env_step"],
            "duplicates": len(stored) - len(set(stored)), "counters_went_back": went_back or None}


def kill_actor(cluster, target: str, when: str, workdir: Path) -> dict:
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    run = Path(f"runs/{target.replace(' ', '-')}-{when}")
    os.chdir(workdir)
    config = RunConfig.from_flat({**BASE, "total_steps": TOTAL})
    if when == "after resume":
        RayRuntime(config.replace(total_steps=FIRST, checkpoint_interval=FIRST), run).run()
        runtime = RayRuntime(config, run, resume=True)
    else:
        runtime = RayRuntime(config, run)
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(last=runtime.run()), daemon=True)
    thread.start()
    key = {"env worker": "env worker 0"}.get(target, target)
    # Before the first checkpoint: once collection is under way; after a resume: as soon as the actor is up.
    wait_until(lambda: key in getattr(runtime, "pids", {}) and (when == "after resume" or runtime.env_step > 500), 300)
    os.kill(runtime.pids[key], signal.SIGKILL)
    thread.join(600)
    found = [e for e in events(runtime.run_dir) if e["event"].startswith(target.split()[0]) and "restarted" in e["event"]]
    event = found[0] if found else {}
    lost_t = event.get("lost_transitions", event.get("lost_transitions_at_least"))
    lost_u = None
    if "lost_updates_min" in event:
        lost_u = f"{event['lost_updates_min']}-{event['lost_updates_max']}"
    return {**outcome(runtime.run_dir, TOTAL), "restart_seen": bool(found), "transitions_lost": lost_t, "updates_lost": lost_u,
            "restored_from_log": event.get("restored_from_log")}


def kill_driver(cluster, when: str, workdir: Path) -> dict:
    run = f"runs/driver-{when.replace(' ', '-')}"
    base = [sys.executable, "-m", "afterstate_rl", "train", "--address", cluster.address]
    flat = {**BASE, "algo": "as-sac"}
    if when == "after resume":
        subprocess.run([*base, "--steps", str(FIRST), "--run-dir", run, *sets({**flat, "checkpoint_interval": FIRST})],
                       cwd=workdir, check=True, capture_output=True)
        driver = subprocess.Popen([*base, "--resume", run, "--steps", str(TOTAL)], cwd=workdir,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        start = FIRST
    else:
        driver = subprocess.Popen([*base, "--steps", str(TOTAL), "--run-dir", run, *sets(flat)], cwd=workdir,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        start = 0
    path = workdir / run
    # Kill once the run has logged some way past where it started (past every checkpoint it wrote).
    wait_until(lambda: (path / "metrics.parquet").exists() and metrics(path)[-1]["env_step"] >= start + 400, 300)
    time.sleep(1.0)
    driver.send_signal(signal.SIGKILL)
    driver.wait(30)
    before = metrics(path)[-1]
    resumed = subprocess.run([*base, "--resume", run], cwd=workdir, capture_output=True, text=True, check=False)
    if resumed.returncode != 0:
        return {"finished": False, "error": resumed.stderr[-2000:]}
    event = [e for e in events(path) if e["event"] == "resumed"][-1]
    restored = event["restored_snapshot"] + event["restored_from_log"]
    return {**outcome(path, TOTAL), "restart_seen": True,
            "transitions_lost": max(0, before["replay_size"] - restored), "transitions_lost_note": "vs. the last metrics row before the kill",
            "updates_lost": f"<= {max(0, before['policy_updates'] - event['policy_updates'])} (last logged {before['policy_updates']}, "
                            f"restored {event['policy_updates']}; checkpoint held {event['checkpoint_policy_updates']})",
            "restored_from_log": event["restored_from_log"]}


def second_driver(cluster, when: str, workdir: Path) -> dict:
    """A second driver on a folder that one trains: started by `train` before the first
    checkpoint, or by `--resume` after one. The second tries `train --run-dir` and `--resume`."""
    run = f"runs/second-driver-{when.replace(' ', '-')}"
    base = [sys.executable, "-m", "afterstate_rl", "train", "--address", cluster.address]
    if when == "after resume":
        subprocess.run([*base, "--steps", str(FIRST), "--run-dir", run, *sets({**BASE, "checkpoint_interval": FIRST})],
                       cwd=workdir, check=True, capture_output=True)
        first = subprocess.Popen([*base, "--resume", run, "--steps", str(TOTAL)], cwd=workdir, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True)
    else:
        first = subprocess.Popen([*base, "--steps", str(TOTAL), "--run-dir", run, *sets(BASE)], cwd=workdir,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    path = workdir / run
    start = FIRST if when == "after resume" else 0
    # The first driver holds the folder (its lock names its pid) and trains past where it started.
    wait_until(lambda: (path / ".lock").exists() and f'"pid": {first.pid}' in (path / ".lock").read_text()
               and (path / "metrics.parquet").exists() and metrics(path)[-1]["env_step"] > start, 300)
    tries = {}
    for name, args in (("train --run-dir", ["--steps", str(TOTAL), "--run-dir", run, *sets(BASE)]), ("--resume", ["--resume", run])):
        second = subprocess.run([*base, *args], cwd=workdir, capture_output=True, text=True, timeout=300, check=False)
        tries[name] = {"exit_code": second.returncode, "message": second.stderr.strip().splitlines()[-1] if second.stderr.strip() else ""}
    first.wait(600)
    refused = all(t["exit_code"] == 2 and "is in use" in t["message"] for t in tries.values())
    return {**outcome(path, TOTAL), "refused": refused, "second": tries, "first_exit_code": first.returncode}


def lose_node(cluster, when: str, workdir: Path) -> dict:
    """The env workers' node is removed (its raylet dies) once collection is under way."""
    from afterstate_rl.distributed.ray_runtime import RayRuntime
    from afterstate_rl.run.loop import RunStoppedError

    node = cluster.add_node(num_cpus=1, resources={"doomed": 2})
    cluster.wait_for_nodes()
    os.chdir(workdir)
    config = RunConfig.from_flat({**BASE, "total_steps": 100 * TOTAL, "worker_resource": "doomed", "resource_wait_s": 10})
    runtime = RayRuntime(config, Path(f"runs/node-{when.replace(' ', '-')}"))
    result: dict = {}

    def target() -> None:
        try:
            result["last"] = runtime.run()
        except Exception as exc:  # what the run ends with is the result
            result["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    wait_until(lambda: runtime.env_step > 500, 300)
    removed_at = runtime.env_step
    cluster.remove_node(node)
    began = time.perf_counter()
    thread.join(600)
    error = result.get("error")
    newest = list_checkpoints(runtime.run_dir)[-1:]
    return {"finished": False, "stopped_cleanly": isinstance(error, RunStoppedError), "stop_after_s": round(time.perf_counter() - began, 1),
            "env_step_at_removal": removed_at, "final_checkpoint": newest[0].name if newest else None,
            "final_checkpoint_written": bool(error) and "its final checkpoint" in str(error) and "was written" in str(error),
            "message": str(error) if error else None}


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__, json_default="benchmarks/results/faults.json")
    p.add_argument("--targets", nargs="*", default=list(TARGETS))
    p.add_argument("--when", nargs="*", default=["before first checkpoint", "after resume"], choices=["before first checkpoint", "after resume"])
    args = parse(p, argv, __spec__.name)
    if args.tiny:
        args.targets, args.when = ["replay"], ["before first checkpoint"]
    import ray
    from ray.cluster_utils import Cluster

    args.json = args.json.resolve()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address)
    results = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for target in args.targets:
                for when in args.when:
                    if target == "node" and when == "after resume":  # a node lost is the same case at any time
                        continue
                    started = time.perf_counter()
                    try:
                        case = {"driver": kill_driver, "second driver": second_driver, "node": lose_node}.get(target, None)
                        row = case(cluster, when, Path(tmp)) if case else kill_actor(cluster, target, when, Path(tmp))
                    except Exception as exc:  # a case that breaks is a result, not a crash of the benchmark
                        row = {"finished": False, "error": f"{type(exc).__name__}: {exc}"}
                    row = {"killed": target, "when": when, **row, "wall_s": round(time.perf_counter() - started, 1)}
                    print(json.dumps(row), flush=True)
                    results.append(row)
                    finish(args, {"tiny": args.tiny, "cases": results})  # after every case: a crash keeps the ones before
    finally:
        ray.shutdown()
        cluster.shutdown()
    print("\n| killed | when | finished | transitions lost | updates lost | duplicates | counters went back |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['killed']} | {r['when']} | {r.get('finished')} | {r.get('transitions_lost')} | {r.get('updates_lost')} | "
              f"{r.get('duplicates')} | {r.get('counters_went_back') or 'no'} |")
    for r in results:
        if r["killed"] == "second driver":
            print(f"second driver ({r['when']}): refused {r.get('refused')}, first run finished {r.get('finished')}: {r.get('second')}")
        elif r["killed"] == "node":
            print(f"node ({r['when']}): stopped in {r.get('stop_after_s')} s, final checkpoint {r.get('final_checkpoint')}: {r.get('message')}")
    return finish(args, {"tiny": args.tiny, "cases": results})


if __name__ == "__main__":
    main()
