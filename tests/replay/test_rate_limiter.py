"""The samples-per-insert rate limiter: pure logic, deadlock refusal, and through the replay actor."""

import threading
import time

import numpy as np
import pytest
import ray

from afterstate_rl.run.config import ConfigError, RunConfig
from afterstate_rl.replay.rate_limiter import RateLimiterConfigError, SampleToInsertRatio
from afterstate_rl.envs import Chunk

SPI, MIN_SIZE, CHUNK, SAMPLE = 4.0, 100, 10, 32
TOLERANCE = 2 * (CHUNK * SPI + SAMPLE) / 2


def drive(producer_every: int, consumer_every: int, ticks: int = 20_000) -> list[float]:
    """Producer inserts CHUNK every `producer_every` ticks, the consumer samples SAMPLE every
    `consumer_every` ticks, each only when the limiter lets it. Returns the sampled/owed gap."""
    limiter = SampleToInsertRatio(SPI, MIN_SIZE, TOLERANCE, ("policy",))
    size, gaps = 0, []
    for t in range(ticks):
        if t % producer_every == 0 and limiter.can_insert(CHUNK, size):
            limiter.inserts += CHUNK
            size += CHUNK
        if t % consumer_every == 0 and limiter.can_sample("policy", SAMPLE, size):
            limiter.samples["policy"] += SAMPLE
        if size >= MIN_SIZE:
            gaps.append(max(0, limiter.inserts - MIN_SIZE) * SPI - limiter.samples["policy"])
    assert limiter.inserts > 10 * MIN_SIZE  # both sides kept moving: no deadlock
    return gaps


@pytest.mark.parametrize("producer_every, consumer_every", [(1, 7), (7, 1), (1, 1)])
def test_ratio_held_within_tolerance_whichever_side_is_slow(producer_every, consumer_every):
    gaps = drive(producer_every, consumer_every)
    assert max(gaps) <= TOLERANCE + CHUNK * SPI and min(gaps) >= -TOLERANCE - SAMPLE


def test_deadlocking_settings_are_refused_with_their_numbers():
    with pytest.raises(RateLimiterConfigError, match=r"tolerance 10 .* inserts of 256 .* 64 samples per insert .* samples of 1024"):
        SampleToInsertRatio.check(64, 10, 1000, 10_000, 256, 1024)
    with pytest.raises(RateLimiterConfigError, match=r"minimum replay size to sample \(20000\) is above the replay capacity \(10000\)"):
        SampleToInsertRatio.check(64, 1e9, 20_000, 10_000, 256, 1024)
    SampleToInsertRatio.check(64, (256 * 64 + 1024) / 2, 1000, 10_000, 256, 1024)  # the boundary is fine
    with pytest.raises(RateLimiterConfigError, match=r"must be at least \(256·64 \+ 1024\)/2 = 8704"):
        SampleToInsertRatio.check(64, 8703, 1000, 10_000, 256, 1024)  # one below it is not


def test_run_config_refuses_a_deadlocking_ray_run_before_any_work():
    with pytest.raises(ConfigError, match="can deadlock"):
        RunConfig.from_flat({"runtime": "ray", "limiter_tolerance": 100})
    with pytest.raises(ConfigError, match="above the replay capacity"):
        RunConfig.from_flat({"runtime": "ray", "warmup_steps": 5000, "buffer_size": 4000})
    RunConfig.from_flat({"runtime": "ray", "limiter_tolerance": 100, "rate_limiter": False})  # limiter off


def rows(n: int) -> dict:
    return {"obs": np.zeros((n, 3), np.float32), "action": np.zeros((n, 1), np.float32), "reward": np.zeros(n, np.float32),
            "next_obs": np.zeros((n, 3), np.float32), "terminated": np.zeros(n, np.float32)}


@pytest.mark.parametrize("slow_side", ["sampler", "inserter"])
def test_replay_actor_holds_the_ratio_when_one_side_is_slow(ray_local, tmp_path, slow_side):
    from afterstate_rl.distributed.replay_actor import ReplayActor

    config = RunConfig.from_flat({"runtime": "ray", "env": "Pendulum-v1", "buffer_size": 100_000, "updates_per_step": SPI / SAMPLE,
                                  "limiter_tolerance": TOLERANCE, "warmup_steps": MIN_SIZE, "batch_size": SAMPLE,
                                  "chunk_size": CHUNK, "num_envs": 2, "sample_batches": 1})
    assert config.ray_plan.limiter == (SPI, TOLERANCE) and config.ray_plan.min_replay_size == MIN_SIZE
    replay = ReplayActor.remote(config, ("policy",), str(tmp_path))
    ray.get(replay.stats.remote())  # started
    stop = threading.Event()

    def insert_loop():
        seq = 0
        while not stop.is_set():
            try:
                ray.get(replay.insert.remote(Chunk(rows(CHUNK), lanes=1), (0, 0, seq)))
                seq += 1
            except ray.exceptions.RayActorError:  # killed at the end of the test while waiting
                return
            if slow_side == "inserter":
                time.sleep(0.02)

    def sample_loop():
        while not stop.is_set():
            try:
                ray.get(replay.sample.remote("policy", SAMPLE, 1))
            except ray.exceptions.RayActorError:
                return
            if slow_side == "sampler":
                time.sleep(0.02)

    threads = [threading.Thread(target=insert_loop, daemon=True), threading.Thread(target=sample_loop, daemon=True)]
    for t in threads:
        t.start()
    time.sleep(3.0)
    stats = ray.get(replay.stats.remote())
    stop.set()
    counted = stats["inserted"] - MIN_SIZE
    assert counted > 10 * CHUNK
    gap = counted * SPI - stats["samples"]["policy"]
    assert -TOLERANCE - SAMPLE <= gap <= TOLERANCE + CHUNK * SPI, stats
    blocked = stats["blocked_insert_s"] if slow_side == "sampler" else stats["blocked_sample_s"]
    assert blocked > 1.0, stats  # the fast side was held back, not the slow one
    ray.kill(replay)


def test_the_band_is_inclusive_at_exactly_the_tolerance_and_counts_the_request():
    """Sampling n: owed − (sampled + n) ≥ −tolerance; inserting n: owed after it − sampled ≤
    tolerance for every consumer; nothing is owed for the first min_size inserts."""
    limiter = SampleToInsertRatio(samples_per_insert=2.0, min_size=10, tolerance=8.0, consumers=("a", "b"))
    assert limiter.can_insert(1000, size=9) and not limiter.can_sample("a", 1, size=9)  # below min_size
    limiter.inserts = 20  # 10 counted: 20 sampled transitions owed to each consumer
    assert limiter.ratio("a") == 0.0 and limiter.can_sample("a", 1, size=10)
    assert limiter.can_sample("a", 28, size=20) and not limiter.can_sample("a", 29, size=20)  # 20 − 28 = −8; 20 − 29 = −9
    limiter.samples["a"] = 10
    assert limiter.can_sample("a", 18, size=20) and not limiter.can_sample("a", 19, size=20)
    assert limiter.can_sample("b", 28, size=20)  # each consumer has its own count
    limiter.samples = {"a": 20, "b": 22}
    assert not limiter.can_insert(5, size=20)  # (20 + 5 − 10)·2 − 20 = 10 > 8: consumer a is too far behind
    limiter.samples["a"] = 22
    assert limiter.can_insert(5, size=20) and not limiter.can_insert(6, size=20)  # 30 − 22 = 8; 32 − 22 = 10
    assert limiter.ratio("a") == pytest.approx(2.2)
    warm = SampleToInsertRatio(2.0, 10, 8.0, ("a",), inserts=10)
    assert warm.ratio("a") is None and not warm.can_sample("a", 9, size=10) and warm.can_sample("a", 8, size=10)
    assert warm.can_insert(4, size=10) and not warm.can_insert(5, size=10)  # at min_size the band holds: (5·2 − 0) > 8
    restored = SampleToInsertRatio(2.0, 10, 8.0, ("a", "b"), inserts=30, samples={"a": 40})
    assert restored.samples == {"a": 40, "b": 0}


def test_a_limiter_that_cannot_work_is_refused():
    with pytest.raises(RateLimiterConfigError, match="samples_per_insert must be > 0, got 0"):
        SampleToInsertRatio.check(0, 1e9, 10, 100, 1, 1)
    SampleToInsertRatio.check(1, 1e9, 100, 100, 1, 1)  # sampling starts when the replay is exactly full
