"""A write the run needs that fails (a full disk, a file-size limit, a folder that became a file):
one line naming the path and what survived, a final checkpoint where one can still be written,
the resume hint, no temporary files left behind, and a run that finished before the failure
says so."""

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest
from afterstate_rl.run import metrics
from afterstate_rl.run.checkpoint import list_checkpoints, write_torch_file
from conftest import applicable, as_sets

from afterstate_rl.cli import main

SAC = ["--algo", "sac"]


def _leftovers(run: Path) -> list[Path]:
    return [p for p in run.rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".tmp_step_")]


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.slow  # two training processes of their own, 20 s
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE and SIGXFSZ as Linux has them")
def test_a_checkpoint_the_disk_refuses_stops_the_run_at_the_newest_whole_one(tiny, tmp_path):
    """A real write failure: the file-size limit of the process (EFBIG from the OS, as a full disk
    gives ENOSPC). The replay snapshot grows with the run, so the checkpoints before it fit."""
    run = tmp_path / "run"
    # state.pt of these networks is about 80 KB, the replay about 36 bytes per transition: the
    # checkpoint at step 2,400 fits under 90 KB per file, the one at 2,600 does not.
    args = [sys.executable, "-m", "afterstate_rl", "train", *SAC, "--run-dir", str(run), "--steps", "3000",
            *as_sets(applicable({**tiny, "algo": "sac", "eval_episodes": 1}))]
    limit = ("import resource, signal, sys, runpy; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
             "resource.setrlimit(resource.RLIMIT_FSIZE, (90_000, 90_000)); sys.argv = ['afterstate', *sys.argv[1:]]; "
             "runpy.run_module('afterstate_rl', run_name='__main__')")
    done = subprocess.run([sys.executable, "-c", limit, *args[3:]], capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 1
    line = _one_line(done.stderr)
    names = [p.name for p in list_checkpoints(run)]
    assert names[-1] == "step_000000002400", names
    assert f"{run / 'checkpoints' / 'step_000000002600' / 'replay.arrow'}: " in line
    assert "the run stopped at env step 2600" in line and f"the newest whole checkpoint is {run / 'checkpoints' / names[-1]}" in line
    assert f"continue with: afterstate train --resume {run}" in line
    assert _leftovers(run) == [] and not (run / ".lock").exists()
    resumed = subprocess.run([*args[:3], "train", "--resume", str(run)], capture_output=True, text=True, timeout=300, check=False)
    assert resumed.returncode == 0, resumed.stderr
    assert list_checkpoints(run)[-1].name == "step_000000003000"


def test_a_failed_metrics_write_mid_run_still_gets_a_final_checkpoint(tiny, tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    real, calls = metrics.pq.write_table, []

    def full_disk(table, where, *a, **k):
        calls.append(where)
        if len(calls) == 4:  # rows of step 400: the checkpoint of step 200 is whole
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(where))
        return real(table, where, *a, **k)

    monkeypatch.setattr(metrics.pq, "write_table", full_disk)
    assert main(["train", *SAC, "--run-dir", str(run), "--steps", "1000", *as_sets(applicable({**tiny, "algo": "sac"}))]) == 1
    line = _one_line(capsys.readouterr().err)
    assert f"{run / 'metrics.parquet.tmp'}: No space left on device; the run stopped at env step 400" in line
    assert f"its final checkpoint {run / 'checkpoints' / 'step_000000000400'} was written" in line
    assert [p.name for p in list_checkpoints(run)] == ["step_000000000200", "step_000000000400"]
    assert _leftovers(run) == []
    monkeypatch.setattr(metrics.pq, "write_table", real)
    assert main(["train", "--resume", str(run)]) == 0  # the lock was released, the final checkpoint resumes
    assert list_checkpoints(run)[-1].name == "step_000000001000"


def test_a_run_that_finished_before_its_last_write_failed_says_it_finished(tiny, tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"

    def fails(self):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path))

    monkeypatch.setattr(metrics.MetricsLog, "close", fails)
    assert main(["train", *SAC, "--run-dir", str(run), "--steps", "400", *as_sets(applicable({**tiny, "algo": "sac"}))]) == 1
    line = _one_line(capsys.readouterr().err)
    final = run / "checkpoints" / "step_000000000400"
    assert f"{run / 'metrics.parquet'}: No space left on device; the run had finished: its final checkpoint {final} is whole" in line
    assert "--resume" not in line and final.is_dir()


def test_torch_reporting_a_full_disk_becomes_an_os_error_naming_the_file(tmp_path, monkeypatch):
    import torch

    def stream_fails(obj, f, *a, **k):
        Path(f).write_bytes(b"half")
        try:
            raise RuntimeError("basic_ios::clear: iostream error")
        except RuntimeError:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 59008 vs 58896")

    monkeypatch.setattr(torch, "save", stream_fails)
    target = tmp_path / "state.pt"
    with pytest.raises(OSError) as caught:
        write_torch_file({"x": 1}, target)
    assert caught.value.filename == str(target) and "basic_ios::clear: iostream error" in caught.value.strerror
    assert caught.value.errno in (errno.ENOSPC, errno.EIO) and list(tmp_path.iterdir()) == []

    def other_bug(obj, f, *a, **k):
        raise RuntimeError("cannot pickle a lambda")

    monkeypatch.setattr(torch, "save", other_bug)
    with pytest.raises(RuntimeError, match="cannot pickle"):  # not a write failure: not dressed up as one
        write_torch_file({"x": 1}, target)


def test_the_weight_store_reports_a_learner_state_it_could_not_write(ray_local, tmp_path):
    import ray
    from afterstate_rl.distributed.actor_common import LEARNER_STATE_DIR
    from afterstate_rl.distributed.weight_store import WeightStore

    (tmp_path / LEARNER_STATE_DIR).write_text("")  # a file where the folder goes
    store = WeightStore.remote(str(tmp_path))
    try:
        ray.get(store.publish.remote("policy_state", 1, {"counters": {"policy_updates": 1}}))
        path, reason = ray.get(store.stats.remote())["write_error"]
        assert path.startswith(str(tmp_path / LEARNER_STATE_DIR)) and reason
        assert ray.get(store.get.remote("policy_state")) is not None  # still published: consumers go on until the driver stops
    finally:
        ray.kill(store)
