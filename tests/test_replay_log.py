"""The replay actor's write-ahead log, on its own: order, exactly-once ids, torn tails, pruning."""

import numpy as np

from afterstate_rl.distributed.replay import make_replay
from afterstate_rl.distributed.replay_log import SOURCES_FILE, ChunkId, ReplayLog, Sources
from afterstate_rl.envs import Chunk, VectorStorage, transition_fields


def chunk(start: int, n: int = 4, source: int = 0) -> Chunk:
    rows = {"obs": np.arange(start, start + n, dtype=np.float32)[:, None].repeat(3, 1),
            "action": np.full((n, 1), start, np.float32), "reward": np.arange(n, dtype=np.float32),
            "next_obs": np.zeros((n, 3), np.float32), "terminated": np.zeros(n, np.float32)}
    return Chunk(rows, lanes=2, source=source)


def test_logged_chunks_come_back_in_order_and_bit_for_bit(tmp_path):
    log = ReplayLog(tmp_path / "log")
    log.start_segment(0)
    chunks = [chunk(4 * i) for i in range(5)]
    for i, c in enumerate(chunks):
        log.append(4 * i, ChunkId(0, 0, i), c)
    back = list(log.read_after(8))
    assert [cid.seq for cid, _ in back] == [2, 3, 4]
    for (cid, got), want in zip(back, chunks[2:]):
        assert got.lanes == 2 and got.source == 0
        for name in want.rows:
            np.testing.assert_array_equal(got.rows[name], want.rows[name])
            assert got.rows[name].dtype == want.rows[name].dtype


def test_a_torn_last_record_ends_the_log_without_error(tmp_path):
    log = ReplayLog(tmp_path / "log")
    log.start_segment(0)
    for i in range(3):
        log.append(4 * i, ChunkId(0, 0, i), chunk(4 * i))
    log.close()
    (path,) = [p for _, p in log.segments()]
    path.write_bytes(path.read_bytes()[:-30])  # the process died mid-write
    assert [cid.seq for cid, _ in ReplayLog(tmp_path / "log").read_after(0)] == [0, 1]


def test_snapshot_plus_log_rebuilds_the_buffer_exactly(tmp_path):
    spec = VectorStorage(transition_fields(3, 1))
    live, log, sources = make_replay(spec, 10), ReplayLog(tmp_path / "log"), Sources()
    log.start_segment(0)
    for i in range(2):
        cid = ChunkId(0, 0, i)
        log.append(live.inserted, cid, chunk(4 * i))
        live.add(chunk(4 * i))
        sources.applied(cid, 4)
    live.save(tmp_path / "snap.arrow")
    sources.save(tmp_path / SOURCES_FILE, live.inserted)
    log.start_segment(live.inserted)
    for i in range(2, 6):  # wraps the 10-row ring
        cid = ChunkId(1 if i % 2 else 0, 0, i)
        log.append(live.inserted, cid, chunk(4 * i, source=cid.source))
        live.add(chunk(4 * i, source=cid.source))
        sources.applied(cid, 4)
    restored = make_replay(spec, 10).load(tmp_path / "snap.arrow", spec)
    restored_sources = Sources.load(tmp_path / SOURCES_FILE)
    for cid, c in ReplayLog(tmp_path / "log").read_after(restored.inserted):
        if restored_sources.is_new(cid):
            restored.add(c)
            restored_sources.applied(cid, len(c))
    assert restored.inserted == live.inserted == 24
    for name in live._data:
        np.testing.assert_array_equal(restored._data[name], live._data[name])
    assert restored_sources.counts == sources.counts == {0: 16, 1: 8}


def test_chunk_ids_are_applied_once_in_any_order_and_a_new_epoch_starts_over(tmp_path):
    sources = Sources()
    epoch = sources.next_epoch(3)
    sources.applied(ChunkId(3, epoch, 0), 4)
    assert not sources.is_new(ChunkId(3, epoch, 0))  # Ray re-sent it after a replay restart
    sources.applied(ChunkId(3, epoch, 2), 4)  # an async actor ran seq 2 before seq 1
    assert sources.is_new(ChunkId(3, epoch, 1)) and not sources.is_new(ChunkId(3, epoch, 2))
    sources.applied(ChunkId(3, epoch, 1), 4)
    assert not any(sources.is_new(ChunkId(3, epoch, k)) for k in range(3)) and sources.is_new(ChunkId(3, epoch, 3))
    later = sources.next_epoch(3)  # the worker restarted: its numbering starts again
    assert later == epoch + 1 and sources.is_new(ChunkId(3, later, 0))
    sources.save(tmp_path / SOURCES_FILE, 12)
    back = Sources.load(tmp_path / SOURCES_FILE)
    assert back.applied_ids == sources.applied_ids and back.counts == {3: 12} and back.next_epoch(3) == later + 1
    assert Sources.snapshot_inserted(tmp_path / SOURCES_FILE) == 12


def test_prune_keeps_every_segment_a_kept_snapshot_still_needs(tmp_path):
    log = ReplayLog(tmp_path / "log")
    for start in (0, 8, 16):
        log.start_segment(start)
        log.append(start, ChunkId(0, 0, start), chunk(start, n=8))
    log.close()
    log.prune(covered=8)  # the oldest kept snapshot holds 8 transitions
    assert [s for s, _ in log.segments()] == [8, 16]
    log.prune(covered=15)
    assert [s for s, _ in log.segments()] == [8, 16]  # 8..15 is not all in it
    log.prune(covered=16)
    assert [s for s, _ in log.segments()] == [16]  # the newest segment is never pruned
