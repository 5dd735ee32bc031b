"""The replay in shards (distributed/replay_shards.py): how a run is split over them, how a learner's
batch is drawn across them, and a sharded run end to end (a shard killed: the slow test at the end)."""

import json
import os
import signal
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from afterstate_rl.distributed.replay_shards import ReplayClient, interleave, merge_stats, replay_shards, shard_counts
from afterstate_rl.learners import Batch
from afterstate_rl.run import RunConfig
from afterstate_rl.run.checkpoint import list_checkpoints
from afterstate_rl.run.config import ConfigError
from conftest import applicable

RAY_TINY = {"runtime": "ray", "chunk_size": 32, "sample_batches": 2, "publish_every": 20}


def test_shards_split_the_workers_the_steps_and_the_capacity():
    config = RunConfig.from_flat({"runtime": "ray", "num_workers": 5, "replay_shards": 2, "total_steps": 10_001,
                                  "warmup_steps": 1001, "buffer_size": 50_000})
    first, second = replay_shards(config)
    assert (first.workers, second.workers) == ((0, 2, 4), (1, 3))
    assert (first.total_steps, second.total_steps) == (6000, 4001)  # whole transitions, 3 and 2 of the 5 workers' share
    assert all(type(getattr(s, k)) is int for s in (first, second) for k in ("total_steps", "warmup_steps", "capacity", "min_size"))
    assert (first.capacity, second.capacity) == (30_000, 20_000)
    assert first.warmup_steps + second.warmup_steps == 1001
    assert first.min_size + second.min_size == config.ray_plan.min_replay_size == 1001
    assert (second.name, second.folder, second.log_folder) == ("replay 1", "shard_1", "replay_log/shard_1")
    assert second.snapshot_folders([Path("c/step_1")]) == [Path("c/step_1/shard_1")]
    # One shard is the replay as it always was: its name, its log, the checkpoint's own replay.arrow.
    (only,) = replay_shards(config.replace(replay_shards=1))
    assert (only.name, only.log_folder, only.workers, only.total_steps, only.capacity) == ("replay", "replay_log", tuple(range(5)),
                                                                                          10_001, 50_000)
    assert only.snapshot_folders([Path("c/step_1")]) == [Path("c/step_1")]
    # The smallest run that fits: a shard gets at least one row of capacity and needs at least one row before sampling.
    smallest = RunConfig.from_flat({"runtime": "ray", "num_workers": 2, "replay_shards": 2, "num_envs": 2, "buffer_size": 2,
                                    "batch_size": 1, "warmup_steps": 0, "total_steps": 10})
    assert [(s.capacity, s.min_size) for s in replay_shards(smallest)] == [(1, 1), (1, 1)]


def test_a_config_with_more_shards_than_env_workers_is_refused():
    with pytest.raises(ConfigError, match="replay_shards=3 needs at least as many env workers"):
        RunConfig.from_flat({"runtime": "ray", "num_workers": 2, "replay_shards": 3})
    with pytest.raises(ConfigError, match="replay_shards must be a positive integer"):
        RunConfig.from_flat({"runtime": "ray", "replay_shards": 0})


def test_each_row_picks_its_shard_in_proportion_to_the_shard_sizes():
    rng = np.random.default_rng(0)
    counts = shard_counts([300, 100, 0], 256, 400, rng)
    assert counts.shape == (400, 3) and (counts.sum(axis=1) == 256).all()
    share = counts.sum(axis=0) / counts.sum()
    assert share == pytest.approx([0.75, 0.25, 0.0], abs=0.01)
    assert (counts[:, 0].std() > 0)  # drawn per batch, not a fixed split
    assert shard_counts([0, 0], 64, 2000, rng).sum(axis=0) / (64 * 2000) == pytest.approx([0.5, 0.5], abs=0.01)
    assert (shard_counts([1, 0], 64, 10, rng)[:, 0] == 64).all()  # one row in all: every row is that shard's


def _decode(batch: Batch) -> Batch:
    return batch


def _rows(shard: int, n: int) -> Batch:
    """n rows whose reward is shard·1000 + their index, the other fields carrying the same tag."""
    tag = shard * 1000 + np.arange(n, dtype=np.float32)
    return Batch(tag[:, None].repeat(3, 1).astype(np.uint16), tag[:, None], tag, tag[:, None].repeat(3, 1), np.zeros(n, np.float32),
                 extras={"tag": tag.astype(np.int64)}, decode=_decode)


def test_interleave_puts_every_shard_row_once_into_its_batch_in_random_places():
    rng = np.random.default_rng(1)
    counts = np.array([[3, 5], [6, 2], [0, 8]])
    parts = [_rows(0, 9), _rows(1, 15)]
    batch = interleave(parts, counts, rng)
    assert batch.reward.shape == (3, 8) and batch.obs.shape == (3, 8, 3) and batch.extras["tag"].shape == (3, 8)
    assert (batch.obs.dtype, batch.reward.dtype, batch.extras["tag"].dtype) == (np.uint16, np.float32, np.int64)  # as stored
    assert batch.decode is _decode  # the task kind's decoding travels with the batch
    np.testing.assert_array_equal(batch.obs[..., 0], batch.reward)  # the fields of a row stay together
    np.testing.assert_array_equal(batch.extras["tag"], batch.reward.astype(np.int64))
    # Batch j holds shard k's rows of its own slice of the shard's part, in order of the counts.
    starts = np.cumsum(np.vstack([[0, 0], counts]), axis=0)
    for j in range(3):
        expected = sorted([*range(starts[j, 0], starts[j + 1, 0]), *(1000 + i for i in range(starts[j, 1], starts[j + 1, 1]))])
        assert sorted(batch.reward[j].astype(int).tolist()) == expected
    # Random places: over many draws shard 0's rows are not always first.
    firsts = {int(interleave(parts, counts, rng).reward[1, 0]) // 1000 for _ in range(50)}
    assert firsts == {0, 1}
    (none_from_one,) = [interleave([_rows(0, 4), None], np.array([[4, 0]]), rng)]  # a shard that gives no rows is not called
    assert sorted(none_from_one.reward[0].tolist()) == [0, 1, 2, 3]


def test_merged_stats_add_up_the_shards():
    def shard(inserted: int, samples: int, source: int, pid: int) -> dict:
        return {"size": inserted, "inserted": inserted, "counted": inserted - 10, "duplicates_dropped": 1, "blocked_insert_s": 0.5,
                "blocked_sample_s": 0.25, "restored_inserted": 0, "restored_snapshot": 0, "busy_s": 1.0, "blocked_s": 0.0,
                "samples": {"policy": samples}, "samples_per_insert": {"policy": samples / (inserted - 10)}, "inserted_by_source": {source: inserted}, "consumer_updates": {"policy": samples // 4},
                "pid": pid, "wall_s": 10.0, "busy_fraction": 0.1, "blocked_fraction": 0.0}

    one, two = shard(110, 400, 0, 7), {**shard(60, 200, 1, 8), "wall_s": 12.0, "busy_fraction": 0.3, "blocked_fraction": 0.5}
    merged = merge_stats([one, two])
    assert set(merged) == set(one) | {"pids", "shards"}  # keyed as one replay's, for the driver and the metrics
    assert merged["inserted"] == 170 and merged["samples"] == {"policy": 600} and merged["inserted_by_source"] == {0: 110, 1: 60}
    assert merged["samples_per_insert"]["policy"] == pytest.approx(600 / 150) and merged["counted"] == 150
    assert merged["consumer_updates"] == {"policy": 100} and merged["pids"] == [7, 8] and merged["duplicates_dropped"] == 2
    assert merged["pid"] == 7 and merged["shards"] == [one, two] and merged["wall_s"] == 12.0
    assert merged["busy_fraction"] == pytest.approx(0.2) and merged["blocked_fraction"] == pytest.approx(0.25)
    empty = merge_stats([{**one, "counted": 0}, {**two, "counted": 0}])
    assert empty["samples_per_insert"] == {"policy": None}  # nothing owed yet: no ratio
    assert merge_stats([two]) == {**two, "pids": [8], "shards": [two]}  # one shard: its own stats


def _chunk(start: int, n: int):
    from afterstate_rl.envs import Chunk

    rows = {"obs": np.full((n, 3), start, np.float32), "action": np.zeros((n, 1), np.float32),
            "reward": np.arange(start, start + n, dtype=np.float32), "next_obs": np.zeros((n, 3), np.float32),
            "terminated": np.zeros(n, np.float32)}
    return Chunk(rows, lanes=1)


def test_a_learner_samples_across_the_shards_in_proportion_to_their_sizes(ray_local, tmp_path):
    import ray

    from afterstate_rl.distributed.replay_actor import ReplayActor

    config = RunConfig.from_flat({"runtime": "ray", "env": "Pendulum-v1", "num_workers": 2, "replay_shards": 2, "num_envs": 2,
                                  "total_steps": 400, "warmup_steps": 32, "batch_size": 16, "rate_limiter": False, "buffer_size": 1000})
    shards = [ReplayActor.remote(config, ("policy",), str(tmp_path), k) for k in (0, 1)]
    assert ray.get(shards[1].register.remote(1))["total_steps"] == 200  # each worker's shard, half the run
    ray.get(shards[0].insert.remote(_chunk(0, 200), (0, 0, 0)))
    ray.get(shards[1].insert.remote(_chunk(1000, 40), (1, 0, 0)))
    client = ReplayClient(shards, seed=0)
    taken = []
    for _ in range(60):
        pending = client.request("policy", 16, 2, updates=0)
        assert client.ready(pending, timeout=10.0)
        batch = client.result(pending)
        assert batch.reward.shape == (2, 16)
        taken.append(batch.reward.ravel())
    assert client.sizes == [200, 40]
    rows = np.concatenate(taken[1:])  # the first call, before any size was known, split evenly
    assert (rows >= 1000).mean() == pytest.approx(40 / 240, abs=0.05)
    assert set(rows[rows < 1000].astype(int)) <= set(range(200)) and set(rows[rows >= 1000].astype(int)) <= set(range(1000, 1040))
    stats = merge_stats(client.stats())
    assert stats["inserted"] == 240 and stats["inserted_by_source"] == {0: 200, 1: 40}
    assert stats["samples"]["policy"] == 60 * 32
    for actor in shards:
        ray.kill(actor, no_restart=True)


def test_a_shard_that_collected_its_share_no_longer_holds_its_learners_to_the_ratio(ray_local, tmp_path):
    """Else a learner waiting on it would hold the other shards' inserts back, and they would never finish theirs."""
    import ray

    from afterstate_rl.distributed.replay_actor import ReplayActor

    # One sampled row per inserted one, within 36; each shard's share: 40 steps, 16 before sampling.
    config = RunConfig.from_flat({"runtime": "ray", "env": "Pendulum-v1", "num_workers": 2, "replay_shards": 2, "num_envs": 2,
                                  "total_steps": 80, "warmup_steps": 32, "batch_size": 16, "updates_per_step": 1 / 16,
                                  "chunk_size": 20, "sample_batches": 1, "buffer_size": 1000})
    assert config.ray_plan.limiter == (1.0, 36.0)
    done, collecting = (ReplayActor.remote(config, ("policy",), str(tmp_path / f"s{k}"), k) for k in (0, 1))
    for seq in (0, 1):
        ray.get(done.insert.remote(_chunk(20 * seq, 20), (0, 0, seq)))  # 40: its share
    ray.get(collecting.insert.remote(_chunk(1000, 20), (1, 0, 0)))

    def samples_until_blocked(shard, most: int) -> int:
        for n in range(most):
            ref = shard.sample.remote("policy", 16, 1)
            if not ray.wait([ref], timeout=2.0)[0]:
                return n
        return most

    assert samples_until_blocked(done, 10) == 10  # past 24 owed + 36 tolerance: not held
    assert samples_until_blocked(collecting, 10) == 2  # 4 owed + 36 tolerance: the third would take 48
    ray.get(collecting.insert.remote(_chunk(1020, 20), (1, 0, 1)), timeout=10)  # its share complete
    assert samples_until_blocked(collecting, 5) == 5
    for actor in (done, collecting):
        ray.kill(actor, no_restart=True)


def _check_sharded_run(run_dir: Path, config: RunConfig) -> list[dict]:
    import torch

    from afterstate_rl.replay.buffer import ReplayBuffer

    rows = pq.read_table(run_dir / "metrics.parquet").to_pylist()
    assert rows[-1]["env_step"] >= config.runtime.total_steps
    assert all(r["replay_lost_acknowledged"] == 0 for r in rows)
    shards = replay_shards(config)
    for ckpt in list_checkpoints(run_dir):
        assert not (ckpt / "replay.arrow").exists()
        buffers = [ReplayBuffer.load(ckpt / s.folder / "replay.arrow") for s in shards]
        sources = [json.loads((ckpt / s.folder / "replay_sources.json").read_text()) for s in shards]
        held = torch.load(ckpt / "state.pt", weights_only=True)["runtime"]["env_step"]
        assert int(ckpt.name.removeprefix("step_")) == held == sum(b.inserted for b in buffers)
        for shard, source in zip(shards, sources):  # each shard holds its own workers' chunks only
            assert {int(s) for s in source["counts"]} | {s for s, *_ in source["applied"]} <= set(shard.workers)
    final = [ReplayBuffer.load(list_checkpoints(run_dir)[-1] / s.folder / "replay.arrow") for s in shards]
    stored = [tuple(o) + tuple(a) for b in final for o, a in zip(b._data["obs"][: len(b)].tolist(), b._data["action"][: len(b)].tolist())]
    assert len(stored) == len(set(stored)), "a transition is in the replay twice"
    assert all((run_dir / s.log_folder).is_dir() for s in shards)
    return rows


def test_a_run_with_a_sharded_replay_finishes_with_each_shard_holding_its_workers(tiny, ray_local, tmp_path):
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    config = RunConfig.from_flat(applicable({**tiny, **RAY_TINY, "algo": "sac", "num_workers": 2, "replay_shards": 2, "total_steps": 600}))
    last = RayRuntime(config, tmp_path / "run").run()
    rows = _check_sharded_run(tmp_path / "run", config)
    assert last["policy_samples_per_insert"] == pytest.approx(tiny["batch_size"], rel=0.5)  # the limiter over the union
    assert rows[-1]["policy_updates"] > 0 and rows[-1]["eval_return"] is not None


@pytest.mark.slow  # a fault-tolerance run of about a minute
def test_a_sharded_run_survives_a_killed_shard_and_resumes_with_every_shard(tiny, ray_local, tmp_path):
    import threading
    import time

    from afterstate_rl.distributed.ray_runtime import RayRuntime

    config = RunConfig.from_flat(applicable({**tiny, **RAY_TINY, "algo": "as-sac", "num_workers": 2, "replay_shards": 2,
                                             "total_steps": 1200, "checkpoint_interval": 600}))
    runtime = RayRuntime(config, tmp_path / "run")
    outcome: dict = {}
    thread = threading.Thread(target=lambda: outcome.setdefault("last", runtime.run()), daemon=True)
    thread.start()
    deadline = time.monotonic() + 180
    while not ("replay 1" in getattr(runtime, "pids", {}) and runtime.env_step > 400):
        assert time.monotonic() < deadline and thread.is_alive(), "the run did not get going"
        time.sleep(0.1)
    os.kill(runtime.pids["replay 1"], signal.SIGKILL)
    thread.join(300)
    assert "last" in outcome
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    (restarted,) = [e for e in events if e["event"] == "replay restarted"]
    assert restarted["shard"] == 1 and restarted["restored_from_log"] > 0 and restarted["lost_transitions"] == 0
    _check_sharded_run(tmp_path / "run", config)
    held = int(list_checkpoints(tmp_path / "run")[-1].name.removeprefix("step_"))
    resumed = RayRuntime(config.replace(total_steps=held + 400), tmp_path / "run", resume=True)
    resumed.run()
    rows = _check_sharded_run(tmp_path / "run", config.replace(total_steps=held + 400))
    assert min(r["replay_size"] for r in rows if r["env_step"] > held) > held  # both shards came back from the checkpoint
