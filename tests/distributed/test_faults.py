"""Runs that survive anything, on a 2-node `ray.cluster_utils.Cluster` with a relative run folder:
each actor killed by its pid, before the first checkpoint and right after a resume; the driver
SIGKILLed and resumed. Every case must finish, lose no transition the replay acknowledged, never
duplicate one, and never let a counter go back."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from afterstate_rl.run import RunConfig
from afterstate_rl.run.checkpoint import list_checkpoints
from conftest import applicable, as_sets, own_cluster

pytestmark = pytest.mark.slow  # a fault-tolerance run takes about a minute

FAULT = {"runtime": "ray", "num_workers": 2, "chunk_size": 32, "sample_batches": 2, "publish_every": 20,
         "checkpoint_interval": 10_000, "log_interval": 100, "eval_interval": 1000}


@pytest.fixture(scope="module")
def cluster():
    import ray
    from ray.cluster_utils import Cluster

    own_cluster()
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    ray.init(address=c.address)
    yield c
    ray.shutdown()
    c.shutdown()


def events(run_dir: Path) -> list[dict]:
    path = run_dir / "events.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def run_in_thread(runtime) -> tuple[threading.Thread, dict]:
    outcome: dict = {}

    def target():
        try:
            outcome["last"] = runtime.run()
        except BaseException as exc:  # surfaced by the test
            outcome["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, outcome


def wait_until(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def kill_during_run(runtime, actor: str, after_steps: int = 500) -> None:
    """Run `runtime`, SIGKILL `actor` (a key of its pids) once past `after_steps` env steps, and
    let the run finish; it must not fail."""
    thread, outcome = run_in_thread(runtime)
    wait_until(lambda: actor in getattr(runtime, "pids", {}) and runtime.env_step > after_steps, 180, f"the {actor} to get going")
    os.kill(runtime.pids[actor], signal.SIGKILL)
    thread.join(300)
    assert "error" not in outcome, outcome.get("error")


def replay_rows(run_dir: Path) -> list[tuple]:
    """Every (obs, action) row of the newest checkpoint's replay, to look for duplicates."""
    from afterstate_rl.replay.buffer import ReplayBuffer

    buffer = ReplayBuffer.load(list_checkpoints(run_dir)[-1] / "replay.arrow")
    n = len(buffer)
    return [tuple(o) + tuple(a) for o, a in zip(buffer._data["obs"][:n].tolist(), buffer._data["action"][:n].tolist())]


def check_run(run_dir: Path, total: int) -> list[dict]:
    rows = pq.read_table(run_dir / "metrics.parquet").to_pylist()
    for key in ("env_step", "replay_size", "policy_updates", "model_updates"):
        values = [r[key] for r in rows if r.get(key) is not None]
        assert values == sorted(values), f"{key} went back: {values}"
    assert rows[-1]["env_step"] >= total
    assert not [e for e in events(run_dir) if e["event"] == "env step went back"]
    assert all(r["replay_lost_acknowledged"] == 0 for r in rows if r.get("replay_lost_acknowledged") is not None)
    stored = replay_rows(run_dir)
    assert len(stored) == len(set(stored)), "duplicate transitions in replay"
    return rows


def test_replay_killed_before_the_first_checkpoint_loses_nothing(cluster, tiny, tmp_path, monkeypatch):
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    monkeypatch.chdir(tmp_path)
    config = RunConfig.from_flat({**tiny, **FAULT, "algo": "as-sac", "total_steps": 1600})
    runtime = RayRuntime(config, Path("runs/replay"))  # relative, as the README's default
    thread, outcome = run_in_thread(runtime)
    wait_until(lambda: "replay" in getattr(runtime, "pids", {}) and runtime.env_step > 500, 180, "the run to get going")
    assert [p.name for p in list_checkpoints(runtime.run_dir)] == ["step_000000000000"]  # only the empty one of the start
    os.kill(runtime.pids["replay"], signal.SIGKILL)
    thread.join(300)
    assert "error" not in outcome, outcome.get("error")
    (restarted,) = [e for e in events(runtime.run_dir) if e["event"] == "replay restarted"]
    assert restarted["restored_snapshot"] == 0 and restarted["restored_from_log"] >= 500
    assert restarted["lost_transitions"] == 0
    check_run(runtime.run_dir, 1600)


@pytest.mark.parametrize("role", ["policy", "model"])
def test_learner_killed_right_after_a_resume_restarts_from_the_stored_state(role, cluster, tiny, tmp_path, monkeypatch):
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    monkeypatch.chdir(tmp_path)
    first = RunConfig.from_flat({**tiny, **FAULT, "algo": "as-sac", "total_steps": 800, "checkpoint_interval": 800})
    RayRuntime(first, Path("runs/learner")).run()
    resumed = RayRuntime(first.replace(total_steps=1600), Path("runs/learner"), resume=True)
    thread, outcome = run_in_thread(resumed)
    key = f"{role} learner"
    wait_until(lambda: key in getattr(resumed, "pids", {}), 180, f"the {key} to start")
    os.kill(resumed.pids[key], signal.SIGKILL)
    thread.join(300)
    assert "error" not in outcome, outcome.get("error")
    (restarted,) = [e for e in events(resumed.run_dir) if e["event"] == f"{role} learner restarted"]
    assert restarted["restored_updates"] >= 1  # from the resumed checkpoint's state, at least
    assert 0 <= restarted["lost_updates_min"] <= restarted["lost_updates_max"] <= first.ray.publish_every + first.ray.sample_batches
    check_run(resumed.run_dir, 1600)


def test_mbpo_model_learner_killed_restarts_from_its_last_fit_and_the_run_finishes(cluster, tiny, tmp_path, monkeypatch):
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    monkeypatch.chdir(tmp_path)
    mbpo = {"ensemble_hidden": 32, "rollout_batch_size": 100, "model_train_every": 100, "model_max_epochs": 5,
            "epoch_length": 100, "rollout_schedule": [0, 2, 1, 3]}
    config = RunConfig.from_flat(applicable({**tiny, **FAULT, **mbpo, "algo": "mbpo", "env": "Hopper-v5", "total_steps": 1200}))
    runtime = RayRuntime(config, Path("runs/mbpo"))
    kill_during_run(runtime, "model learner")  # past its first fits
    (restarted,) = [e for e in events(runtime.run_dir) if e["event"] == "model learner restarted"]
    assert restarted["restored_updates"] >= 1  # the state it published after its last finished fit, model buffer included
    rows = check_run(runtime.run_dir, 1200)
    fits = [r["model_fits"] for r in rows if r.get("model_fits") is not None]
    assert fits == sorted(fits) and fits[-1] > fits[0]  # it went on fitting after the restart


def test_env_worker_killed_reports_what_it_lost_and_the_run_finishes(cluster, tiny, tmp_path, monkeypatch):
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    monkeypatch.chdir(tmp_path)
    config = RunConfig.from_flat(applicable({**tiny, **FAULT, "algo": "sac", "total_steps": 1600}))
    runtime = RayRuntime(config, Path("runs/worker"))
    kill_during_run(runtime, "env worker 0")
    (restarted,) = [e for e in events(runtime.run_dir) if e["event"] == "env worker restarted"]
    assert restarted["worker"] == 0 and 0 <= restarted["lost_transitions_at_least"] <= 3 * config.ray_plan.insert_chunk
    check_run(runtime.run_dir, 1600)


def test_driver_sigkilled_then_resumed_continues_without_duplicates(cluster, tiny, tmp_path):
    run = "runs/driver"
    flat = applicable({**tiny, **FAULT, "algo": "sac", "checkpoint_interval": 400})
    sets = as_sets(flat)
    cmd = [sys.executable, "-m", "afterstate_rl", "train", "--algo", "sac", "--steps", "2000", "--run-dir", run,
           "--address", cluster.address, *sets]
    env = dict(os.environ)
    driver = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    def scheduled_checkpoint() -> bool:
        return any(int(p.name.removeprefix("step_")) >= 400 for p in list_checkpoints(tmp_path / run))

    wait_until(lambda: scheduled_checkpoint() or driver.poll() is not None, 240, "a scheduled checkpoint")
    time.sleep(2.0)  # past the checkpoint: what comes after it is only in the replay's log and the learner states
    driver.send_signal(signal.SIGKILL)
    driver.wait(30)
    held = int(list_checkpoints(tmp_path / run)[-1].name.removeprefix("step_"))
    assert 400 <= held < 2000
    held_updates = max(r["policy_updates"] for r in pq.read_table(tmp_path / run / "metrics.parquet").to_pylist())
    resumed = subprocess.run([sys.executable, "-m", "afterstate_rl", "train", "--resume", run, "--address", cluster.address],
                             cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    rows = check_run(tmp_path / run, 2000)
    resumed_rows = [r for r in rows if r["env_step"] > held]
    assert resumed_rows and min(r["replay_size"] for r in resumed_rows) > held  # the log's transitions came back
    (resumed_event,) = [e for e in events(tmp_path / run) if e["event"] == "resumed"]
    # The learners came back from their newest published states, newer than the checkpoint's.
    assert resumed_event["policy_updates"] >= held_updates - flat["publish_every"] - flat["sample_batches"]


def test_ray_run_interrupted_writes_a_final_checkpoint(cluster, tiny, tmp_path):
    run = "runs/interrupted"
    flat = applicable({**tiny, **FAULT, "algo": "sac"})
    sets = as_sets(flat)
    driver = subprocess.Popen([sys.executable, "-m", "afterstate_rl", "train", "--algo", "sac", "--steps", "100000",
                               "--run-dir", run, "--address", cluster.address, *sets],
                              cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    metrics = tmp_path / run / "metrics.parquet"
    wait_until(lambda: metrics.exists() or driver.poll() is not None, 240, "the run to log")
    driver.send_signal(signal.SIGINT)
    _, err = driver.communicate(timeout=120)
    assert driver.returncode == 130, err[-3000:]
    assert "Traceback" not in err and "continue with: afterstate train --resume" in err
    ckpt = list_checkpoints(tmp_path / run)[-1]
    assert int(ckpt.name.removeprefix("step_")) > 0
    assert f"interrupted at step {int(ckpt.name.removeprefix('step_'))};" in err


def test_weight_store_killed_is_an_event_and_the_run_finishes(cluster, tiny, tmp_path, monkeypatch):
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    monkeypatch.chdir(tmp_path)
    config = RunConfig.from_flat(applicable({**tiny, **FAULT, "algo": "as-sac", "total_steps": 1600}))
    runtime = RayRuntime(config, Path("runs/store"))
    kill_during_run(runtime, "weight store")
    (restarted,) = [e for e in events(runtime.run_dir) if e["event"] == "weight store restarted"]
    assert set(restarted["restored_states"]) <= {"policy_state", "model_state"}
    check_run(runtime.run_dir, 1600)


@pytest.mark.parametrize("algo, owner", [("ddpg", "policy"), ("as-ddpg", "model")])
def test_wgan_discriminator_owner_killed_restarts_with_its_discriminator(algo, owner, cluster, tmp_path, monkeypatch):
    """PaintGym's WGAN discriminator lives in one learner (the model learner where there is one,
    else the policy learner): a restarted one takes it back from the state it last published, so
    D and that learner go on counting the same updates."""
    import torch

    from afterstate_rl.distributed.learner_actors import reward_owner
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    monkeypatch.chdir(tmp_path)
    paint = {"env": "afterstate_rl/PaintGym-v0", "algo": algo, "canvas_size": 32, "dataset_limit": 48, "num_envs": 4,
             "max_episode_steps": 10, "batch_size": 16, "hidden_sizes": [32], "buffer_size": 4000, "warmup_steps": 80,
             "updates_per_step": 0.25, "eval_episodes": 2, "reward": "wgan", "progress": False}
    config = RunConfig.from_flat({**FAULT, **paint, "chunk_size": 16, "total_steps": 1600})
    assert reward_owner(config) == owner
    runtime = RayRuntime(config, Path("runs/wgan"))
    kill_during_run(runtime, f"{owner} learner", after_steps=400)
    (restarted,) = [e for e in events(runtime.run_dir) if e["event"] == f"{owner} learner restarted"]
    assert restarted["restored_updates"] >= 1
    state = torch.load(list_checkpoints(runtime.run_dir)[-1] / "state.pt", weights_only=True)
    # The restart counts on from the most its predecessor can have done (lost_updates_max past the
    # restored state); D, restored with that state, missed exactly those: a fresh D would have
    # missed the restored updates as well.
    assert state["runtime"]["wgan"]["updates"] == state["agent"]["counters"][f"{owner}_updates"] - restarted["lost_updates_max"]


def test_a_learner_state_that_cannot_be_written_stops_the_ray_run_with_a_final_checkpoint(cluster, tiny, tmp_path):
    from afterstate_rl.distributed.actor_common import LEARNER_STATE_DIR
    from afterstate_rl.distributed.ray_runtime import RayRuntime
    from afterstate_rl.run.loop import RunStoppedError

    config = RunConfig.from_flat(applicable({**tiny, **FAULT, "algo": "sac", "total_steps": 1600}))
    run = tmp_path / "run"
    runtime = RayRuntime(config, run)
    (run / LEARNER_STATE_DIR).write_text("")  # a file where the learners' states go
    with pytest.raises(RunStoppedError) as stopped:
        runtime.run()
    message = str(stopped.value)
    assert f"{run / LEARNER_STATE_DIR}" in message and "a learner's newest state" in message
    assert "its final checkpoint" in message and "was written" in message and f"--resume {run}" in message
    assert list_checkpoints(run)[-1].name != "step_000000000000" and not (run / ".lock").exists()


def test_a_lost_node_is_reported_with_a_final_checkpoint_and_the_resume_hint(cluster, tiny, tmp_path):
    """The env workers' node dies (its raylet killed): no other node has their resource, so they
    cannot restart; the run stops within resource_wait_s, the learners and replay (on the
    driver's node) still write the final checkpoint."""
    from afterstate_rl.distributed.ray_runtime import RayRuntime
    from afterstate_rl.run.loop import RunStoppedError

    node = cluster.add_node(num_cpus=1, resources={"doomed": 2})
    cluster.wait_for_nodes()
    config = RunConfig.from_flat(applicable({**tiny, **FAULT, "algo": "sac", "total_steps": 100_000, "worker_resource": "doomed",
                                             "resource_wait_s": 5}))
    runtime = RayRuntime(config, tmp_path / "run")
    thread, outcome = run_in_thread(runtime)
    wait_until(lambda: runtime.env_step > 500, 180, "the run to get going")
    cluster.remove_node(node)
    began = time.monotonic()
    thread.join(240)
    assert not thread.is_alive() and time.monotonic() - began < 120
    message = str(outcome["error"])
    assert isinstance(outcome["error"], RunStoppedError), outcome["error"]
    assert "Ray lost node" in message and "env worker 0, env worker 1" in message and "its raylet is gone" in message
    assert "its final checkpoint" in message and f"--resume {runtime.run_dir}" in message
    newest = list_checkpoints(runtime.run_dir)[-1]
    assert f"its final checkpoint {newest} was written" in message and int(newest.name[5:]) >= runtime.env_step > 500
