"""Resume, interrupts and the run folder as a user meets them on the local runtime."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import pyarrow.parquet as pq
import pytest
import yaml

from afterstate_rl.cli import main
from afterstate_rl.run.checkpoint import list_checkpoints
from afterstate_rl.run.folder import RunFolderInUseError, RunLock
from conftest import applicable, as_sets as sets



def train(run, tiny, steps: int, **changes) -> int:
    return main(["train", "--algo", "sac", "--steps", str(steps), "--run-dir", str(run),
                 *sets(applicable({**tiny, "algo": "sac", **changes}))])


def test_steps_given_on_resume_are_stored_and_a_finished_run_says_so(tiny, tmp_path, capsys):
    run = tmp_path / "r"
    assert train(run, tiny, 200) == 0
    assert main(["train", "--resume", str(run), "--steps", "300", "--no-progress"]) == 0
    stored = yaml.safe_load((run / "config.yaml").read_text())["runtime"]
    assert stored["total_steps"] == 300 and stored["progress"] is False
    capsys.readouterr()
    assert main(["train", "--resume", str(run)]) == 2  # nothing left: said, not silently done
    err = capsys.readouterr().err
    assert "already at env step 300 of total_steps=300: nothing to train" in err and f"--resume {run} --steps N" in err
    assert pq.read_table(run / "metrics.parquet").column("env_step").to_pylist()[-1] == 300


def test_resume_keeps_the_checkpoint_it_resumed_from_and_writes_on_schedule(tiny, tmp_path):
    run = tmp_path / "r"
    assert train(run, tiny, 300, checkpoint_interval=200, keep_checkpoints=2) == 0
    assert [p.name for p in list_checkpoints(run)] == ["step_000000000200", "step_000000000300"]
    assert main(["train", "--resume", str(run), "--steps", "500"]) == 0
    # The next checkpoint after 300 is 400 (the schedule's), then the end at 500; 300 survived until 400 existed.
    assert [p.name for p in list_checkpoints(run)] == ["step_000000000400", "step_000000000500"]


def test_corrupt_newest_checkpoint_offers_the_intact_previous_one(tiny, tmp_path, capsys):
    run = tmp_path / "r"
    assert train(run, tiny, 300, checkpoint_interval=200) == 0
    older, newest = list_checkpoints(run)
    (newest / "state.pt").write_bytes(b"not a checkpoint")
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--steps", "400"]) == 2
    err = capsys.readouterr().err
    assert f"The previous checkpoint {older} is intact" in err and f"mv {newest} " in err
    os.replace(newest, newest.with_name("corrupt_" + newest.name))  # what the message says to do
    assert main(["train", "--resume", str(run), "--steps", "400"]) == 0
    assert pq.read_table(run / "metrics.parquet").column("env_step").to_pylist()[-1] == 400


def test_eval_does_not_need_the_replay(tiny, tmp_path):
    run = tmp_path / "r"
    assert train(run, tiny, 200) == 0
    (list_checkpoints(run)[-1] / "replay.arrow").write_bytes(b"truncated")
    assert main(["eval", str(run), "--episodes", "1"]) == 0


def test_truncated_metrics_on_resume_is_reported_and_nothing_written(tiny, tmp_path, capsys):
    run = tmp_path / "r"
    assert train(run, tiny, 200) == 0
    metrics = run / "metrics.parquet"
    metrics.write_bytes(metrics.read_bytes()[:40])
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--steps", "300"]) == 2
    err = capsys.readouterr().err
    assert f"{metrics} cannot be read" in err and "Traceback" not in err
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()} == before


def test_wall_time_counts_from_the_run_start_across_a_resume(tiny, tmp_path):
    run = tmp_path / "r"
    assert train(run, tiny, 200) == 0
    first = pq.read_table(run / "metrics.parquet").column("wall_time").to_pylist()
    assert 0 < first[0] < 120 and first == sorted(first)
    assert main(["train", "--resume", str(run), "--steps", "300"]) == 0
    both = pq.read_table(run / "metrics.parquet").column("wall_time").to_pylist()
    assert both == sorted(both) and both[-1] < first[-1] + 120


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupt_writes_a_final_checkpoint_and_says_how_to_continue(sig, code, tiny, tmp_path, capsys):
    run = tmp_path / "r"
    flat = applicable({**tiny, "algo": "sac", "checkpoint_interval": 100_000, "log_interval": 50})
    proc = subprocess.Popen([sys.executable, "-m", "afterstate_rl", "train", "--algo", "sac", "--steps", "200000",
                             "--run-dir", str(run), *sets(flat)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (run / "metrics.parquet").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    # A second driver on the folder, in either form, is refused while the first one trains.
    for second in (["--resume", str(run)], ["--run-dir", str(run), "--algo", "sac"]):
        assert main(["train", *second]) == 2
        assert f"run folder {run} is in use by pid {proc.pid} on host" in capsys.readouterr().err
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert "Traceback" not in err and f"continue with: afterstate train --resume {run}" in err
    (ckpt,) = list_checkpoints(run)
    step = int(ckpt.name.removeprefix("step_"))
    assert f"interrupted at step {step};" in err and 0 < step < 200_000
    assert main(["train", "--resume", str(run), "--steps", str(step + 100)]) == 0


@pytest.mark.parametrize("env", ["Pendulum-v1", "HalfCheetah-v5", "InvertedPendulum-v5"])  # the last: no task entry here, a MuJoCo env by duck type
def test_a_run_stopped_and_resumed_is_the_run_never_stopped(env, tiny, tmp_path):
    """The envs' own states (simulator, RNG, time limit) are in the checkpoint, so the resumed run
    takes the very transitions and updates the uninterrupted one does."""
    import json

    changes = {"max_episode_steps": 70, "eval_interval": 200, "checkpoint_interval": 200}  # the stop lands mid-episode
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert train(whole, tiny, 400, env=env, **changes) == 0
    assert train(parts, tiny, 200, env=env, **changes) == 0
    assert main(["train", "--resume", str(parts), "--steps", "400"]) == 0
    for run in (whole, parts):
        assert (run / "eval" / "step_000000000400.json").is_file()
    returns = [json.loads((run / "eval" / "step_000000000400.json").read_text())["returns"] for run in (whole, parts)]
    assert returns[0] == returns[1]
    losses = [[(r["env_step"], r["critic_loss"], r["train_return"]) for r in pq.read_table(run / "metrics.parquet").to_pylist()
               if r["env_step"] > 200] for run in (whole, parts)]
    assert losses[0] == losses[1]


def flatten(tree, prefix: str = "") -> dict:
    """Every leaf of a nested state (dicts, lists, tensors, numbers) by its path."""
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in flatten(sub, f"{prefix}{key}.").items()}
    if isinstance(tree, (list, tuple)):
        return {k: v for i, sub in enumerate(tree) for k, v in flatten(sub, f"{prefix}{i}.").items()}
    return {prefix.rstrip("."): tree}


def same_leaf(a, b) -> bool:
    import numpy as np
    import torch

    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


@pytest.mark.parametrize("algo", ["as-sac", "as-td3", "as-ddpg"])
def test_an_afterstate_run_resumed_ends_in_the_state_of_the_run_never_stopped(algo, tiny, tmp_path):
    """Every tensor of the final checkpoint: both learners' networks and optimisers (the model's
    included), α and its optimiser, the counters, the RNG states; and the replay."""
    from afterstate_rl.run import LocalRuntime, RunConfig
    from afterstate_rl.run.checkpoint import load_checkpoint

    def config(steps):
        return RunConfig.from_flat({**tiny, "algo": algo, "total_steps": steps, "max_episode_steps": 70, "checkpoint_interval": 200})

    LocalRuntime(config(300), tmp_path / "whole").run()
    LocalRuntime(config(200), tmp_path / "parts").run()
    LocalRuntime(config(300), tmp_path / "parts", resume=True).run()
    whole, parts = (load_checkpoint(list_checkpoints(tmp_path / r)[-1], {}) for r in ("whole", "parts"))
    assert whole.path.name == parts.path.name == "step_000000000300"
    agent_whole, agent_parts = flatten(whole.agent), flatten(parts.agent)
    assert agent_whole.keys() == agent_parts.keys()
    assert any(k.startswith("model_opt.state.") and k.endswith(".step") for k in agent_whole), sorted(agent_whole)[:20]
    differ = [k for k in agent_whole if not same_leaf(agent_whole[k], agent_parts[k])]
    assert not differ, differ[:10]
    runtime_whole, runtime_parts = flatten(whole.runtime), flatten(parts.runtime)
    timing = {k for k in runtime_whole if "wall" in k or "time" in k}
    differ = [k for k in runtime_whole.keys() - timing if not same_leaf(runtime_whole[k], runtime_parts.get(k))]
    assert not differ, differ[:10]
    assert whole.replay.same_contents(parts.replay)


def test_a_run_stopped_before_its_first_checkpoint_starts_again_and_a_dead_drivers_lock_is_taken_over(tiny, tmp_path, capsys):
    run = tmp_path / "r"
    assert train(run, tiny, 200) == 0
    shutil.rmtree(run / "checkpoints")  # as if killed before its first checkpoint
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (run / ".lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "started": time.time()}))
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert f"was locked by pid {dead.pid}, which is no longer running; taking it over" in err
    assert "holds no checkpoint (stopped before its first): starting it again from step 0" in err
    assert [c.name for c in list_checkpoints(run)] == ["step_000000000200"] and not (run / ".lock").exists()
    assert pq.read_table(run / "metrics.parquet").column("env_step").to_pylist()[0] == 100  # one history, from step 0


def test_a_lock_held_by_a_live_process_or_another_host_is_refused_by_name(tiny, tmp_path):
    run = tmp_path / "r"
    assert train(run, tiny, 200) == 0
    for holder, named in (({"pid": os.getppid(), "host": socket.gethostname()}, f"pid {os.getppid()} on host {socket.gethostname()}"),
                          ({"pid": 1, "host": "elsewhere"}, f"pid 1 on host elsewhere")):
        (run / ".lock").write_text(json.dumps({**holder, "started": 0}))
        with pytest.raises(RunFolderInUseError, match=f"{named}.*rm {run / '.lock'}"):
            RunLock.acquire(run)
        assert main(["train", "--resume", str(run), "--steps", "300"]) == 2
    (run / ".lock").unlink()
    (run / "checkpoints" / ".tmp_step_000000000250").mkdir()  # what a save cut short leaves
    assert main(["train", "--resume", str(run), "--steps", "300", "--no-progress"]) == 0
    assert not list((run / "checkpoints").glob(".tmp_step_*"))
