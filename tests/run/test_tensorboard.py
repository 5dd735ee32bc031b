"""TensorBoard event files beside metrics.parquet: the same scalars, and a resume that does not
show a step twice."""

import math
import struct

import pyarrow.parquet as pq
import pytest

from afterstate_rl.run import LocalRuntime, RunConfig
from afterstate_rl.run.metrics import MetricsLog
from afterstate_rl.run.tensorboard import EVENT_GLOB, EventFileError, ScalarEvents, read_scalars
from conftest import applicable


def parquet_scalars(path) -> dict[str, list[tuple[int, float]]]:
    """metrics.parquet as read_scalars returns events: column -> [(env_step, value)] of its non-null values."""
    rows = pq.read_table(path).to_pylist()
    columns = {k for row in rows for k in row} - {"env_step"}
    return {c: [(r["env_step"], float(r[c])) for r in rows if r.get(c) is not None] for c in columns
            if any(r.get(c) is not None for r in rows)}


def assert_same(events: dict, table: dict) -> None:
    assert set(events) == set(table)
    for tag, points in table.items():
        assert [s for s, _ in events[tag]] == [s for s, _ in points], tag
        for (_, a), (_, b) in zip(events[tag], points):  # events hold float32
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-6, abs=1e-30), tag


def test_a_tiny_run_writes_every_parquet_scalar_as_an_event(tiny, tmp_path):
    run = tmp_path / "run"
    LocalRuntime(RunConfig.from_flat(applicable({**tiny, "algo": "as-sac", "total_steps": 300})), run).run()
    assert len(list(run.glob(EVENT_GLOB))) == 1
    events, table = read_scalars(run), parquet_scalars(run / "metrics.parquet")
    assert {"eval_return", "critic_loss", "actor_loss", "dynamics_loss", "updates", "wall_time"} <= set(events)
    assert [s for s, _ in events["eval_return"]] == [200, 300]  # eval_interval 200, the final step
    assert_same(events, table)


def test_resume_purges_the_steps_it_logs_again(tiny, tmp_path):
    run = tmp_path / "run"
    first = {**tiny, "algo": "sac", "total_steps": 400, "checkpoint_interval": 200}
    LocalRuntime(RunConfig.from_flat(applicable(first)), run).run()
    before = read_scalars(run)
    assert [s for s, _ in before["critic_loss"]] == [200, 300, 400]
    # Back to the step-200 checkpoint: the rows after it are logged again, once.
    (run / "checkpoints" / "step_000000000400").rename(run / "corrupt_400")
    LocalRuntime(RunConfig.from_flat(applicable({**first, "total_steps": 500})), run, resume=True).run()
    assert len(list(run.glob(EVENT_GLOB))) == 2
    after = read_scalars(run)
    assert [s for s, _ in after["critic_loss"]] == [200, 300, 400, 500]
    assert after["critic_loss"][0] == before["critic_loss"][0]  # kept from the first run's file
    assert_same(after, parquet_scalars(run / "metrics.parquet"))


def test_metrics_log_rows_and_purge(tmp_path):
    log = MetricsLog(tmp_path / "metrics.parquet")
    for step in (100, 200, 300):
        log.append({"env_step": step, "eval_return": None if step == 200 else -step / 10, "loss": float(step), "name": "x"})
    log.close()
    assert read_scalars(tmp_path) == {"eval_return": [(100, -10.0), (300, -30.0)], "loss": [(100, 100.0), (200, 200.0), (300, 300.0)]}
    resumed = MetricsLog(tmp_path / "metrics.parquet", resume_step=200)
    assert [r["env_step"] for r in resumed.rows] == [100, 200]
    resumed.flush()  # the purge is on disk before any new row
    assert read_scalars(tmp_path) == {"eval_return": [(100, -10.0)], "loss": [(100, 100.0), (200, 200.0)]}
    resumed.append({"env_step": 300, "loss": 3.0})
    resumed.close()
    resumed.append({"env_step": 400, "loss": 4.0})  # reopened after close: a new file, no second purge
    resumed.close()
    assert read_scalars(tmp_path)["loss"] == [(100, 100.0), (200, 200.0), (300, 3.0), (400, 4.0)]


def test_bad_event_files_and_values_are_refused(tmp_path):
    with pytest.raises(ValueError, match="purge_step must be >= 0 or None, got -1"):
        ScalarEvents(tmp_path, purge_step=-1)
    events = ScalarEvents(tmp_path)
    events.add({"env_step": 1, "x": 1.0})
    events.close()
    (path,) = tmp_path.glob(EVENT_GLOB)
    data = path.read_bytes()
    path.write_bytes(data[:-3])
    with pytest.raises(EventFileError, match="truncated record"):
        read_scalars(tmp_path)
    path.write_bytes(struct.pack("<Q", 5) + data[8:])
    with pytest.raises(EventFileError, match="bad length checksum"):
        read_scalars(tmp_path)
