"""The replay actor's write-ahead log, on its own: order, exactly-once ids, torn tails, pruning."""

import numpy as np

from afterstate_rl.replay.buffer import REPLAY_FILE, load_replay, make_replay
from afterstate_rl.replay.log import SOURCES_FILE, ChunkId, LoggedReplay, ReplayLog, Sources
from afterstate_rl.envs import Chunk, VectorStorage, transition_fields


def chunk(start: int, n: int = 4, source: int = 0) -> Chunk:
    rows = {"obs": np.arange(start, start + n, dtype=np.float32)[:, None].repeat(3, 1),
            "action": np.full((n, 1), start, np.float32), "reward": np.arange(n, dtype=np.float32),
            "next_obs": np.zeros((n, 3), np.float32), "terminated": np.zeros(n, np.float32)}
    return Chunk(rows, lanes=2, source=source)


def test_logged_chunks_come_back_in_order_and_bit_for_bit(tmp_path):
    log = ReplayLog(tmp_path / "run" / "replay_log")  # made with its parents
    log.start_segment()
    chunks = [chunk(4 * i, n=3, source=1) for i in range(5)]  # 3 rows: buffers of 12 and 36 bytes, not 8-aligned
    for i, c in enumerate(chunks):
        log.append(3 * i, ChunkId(1, 2, i), c)
    back = list(log.read_after(6))
    assert [cid for cid, _ in back] == [ChunkId(1, 2, k) for k in (2, 3, 4)]
    for (cid, got), want in zip(back, chunks[2:]):
        assert got.lanes == 2 and got.source == 1
        for name in want.rows:
            np.testing.assert_array_equal(got.rows[name], want.rows[name])
            assert got.rows[name].dtype == want.rows[name].dtype


def test_a_torn_last_record_ends_the_log_without_error(tmp_path):
    log = ReplayLog(tmp_path / "log")
    log.start_segment()
    for i in range(3):
        log.append(4 * i, ChunkId(0, 0, i), chunk(4 * i))
    log.close()
    (path,) = [p for _, p in log.segments()]
    path.write_bytes(path.read_bytes()[:-30])  # the process died mid-write
    assert [cid.seq for cid, _ in ReplayLog(tmp_path / "log").read_after(0)] == [0, 1]


def test_a_torn_or_empty_segment_does_not_hide_the_segments_after_it(tmp_path):
    log = ReplayLog(tmp_path / "log")
    for i, start in enumerate((0, 4)):  # the replay died mid-write in segment 0, and restarted at 4
        log.start_segment()
        log.append(start, ChunkId(0, i, 0), chunk(start))
        log.append(start + 4, ChunkId(0, i, 1), chunk(start + 4))
    log.close()
    first = log.segments()[0][1]
    first.write_bytes(first.read_bytes()[:-30])
    (tmp_path / "log" / "from_000000000002.arrow").write_bytes(b"")  # created, nothing written
    assert [(cid.epoch, cid.seq) for cid, _ in log.read_after(0)] == [(0, 0), (1, 0), (1, 1)]


SPEC = VectorStorage(transition_fields(3, 1))


def restore(checkpoints, log_folder, capacity=10, with_log=True):
    """What a (re)started replay actor holds: the newest snapshot that loads, then the log."""
    log = ReplayLog(log_folder) if with_log else None
    return LoggedReplay.restore(checkpoints, lambda: make_replay(SPEC, capacity), lambda p: load_replay(p, SPEC), log)


def test_snapshot_plus_log_rebuilds_the_buffer_exactly_and_drops_a_resent_chunk(tmp_path):
    checkpoints = [tmp_path / "checkpoints" / f"step_{k}" for k in (1, 2)]
    live = restore([], tmp_path / "log")
    assert live.buffer.inserted == 0 and live.restored_snapshot == 0
    for i in range(2):
        assert live.insert(ChunkId(0, 0, i), chunk(4 * i))
    checkpoints[0].mkdir(parents=True)
    assert live.snapshot(checkpoints[0] / REPLAY_FILE, checkpoints[:1]) == 8
    for i in range(2, 6):  # after the snapshot, from two sources; wraps the 10-row ring
        source = i % 2
        assert live.insert(ChunkId(source, 0, i), chunk(4 * i, source=source))
    assert not live.insert(ChunkId(1, 0, 3), chunk(12, source=1)) and live.duplicates == 1  # re-sent: dropped
    assert not live.insert(ChunkId(0, 0, 2), chunk(8)) and live.duplicates == 2
    assert live.buffer.inserted == 24

    back = restore(checkpoints[:1], tmp_path / "log")  # the actor was killed: snapshot + log
    assert back.restored_snapshot == 8 and back.restored_inserted == 24
    assert back.buffer.same_contents(live.buffer) and back.buffer.inserted == live.buffer.inserted
    assert back.sources.applied_ids == live.sources.applied_ids and back.sources.counts == {0: 16, 1: 8}
    assert not back.insert(ChunkId(0, 0, 4), chunk(16)) and back.buffer.inserted == 24  # Ray re-sends an unanswered insert
    without_log = restore(checkpoints[:1], tmp_path / "log", with_log=False)
    assert without_log.buffer.inserted == 8  # the snapshot alone: the log is what keeps the rest

    # After the restart it goes on logging; a newer snapshot that is corrupt is skipped for the older one.
    assert back.insert(ChunkId(0, 1, 0), chunk(100))
    checkpoints[1].mkdir()
    assert [start for start, _ in back.log.segments()] == [0, 8, 24]
    back.snapshot(checkpoints[1] / REPLAY_FILE, checkpoints)
    # The oldest kept checkpoint holds 8 transitions: segment 0 (before it) goes, 8 and 24 stay.
    assert [start for start, _ in back.log.segments()] == [8, 24]
    assert back.insert(ChunkId(0, 1, 1), chunk(104))
    assert [start for start, _ in back.log.segments()] == [8, 24, 28]
    (checkpoints[1] / REPLAY_FILE).write_bytes(b"torn")
    again = restore(checkpoints, tmp_path / "log")
    assert again.restored_snapshot == 8 and again.buffer.same_contents(back.buffer) and again.buffer.inserted == 32
    for name in live.buffer.fields:
        np.testing.assert_array_equal(again.buffer.contents()[name], back.buffer.contents()[name])


def test_chunk_ids_are_applied_once_in_any_order_and_a_new_epoch_starts_over(tmp_path):
    sources = Sources()
    epoch = sources.next_epoch(3)
    sources.applied(ChunkId(3, epoch, 0), 4)
    assert not sources.is_new(ChunkId(3, epoch, 0))  # Ray re-sent it after a replay restart
    sources.applied(ChunkId(3, epoch, 2), 4)  # an async actor ran seq 2 before seq 1
    assert sources.is_new(ChunkId(3, epoch, 1)) and not sources.is_new(ChunkId(3, epoch, 2))
    sources.applied(ChunkId(3, epoch, 1), 4)
    assert not any(sources.is_new(ChunkId(3, epoch, k)) for k in range(3)) and sources.is_new(ChunkId(3, epoch, 3))
    assert sources.applied_ids[(3, epoch)] == (2, set())  # kept compact: every seq up to 2
    later = sources.next_epoch(3)  # the worker restarted: its numbering starts again
    assert later == epoch + 1 and sources.is_new(ChunkId(3, later, 0))
    sources.save(tmp_path / SOURCES_FILE, 12)
    back = Sources.load(tmp_path / SOURCES_FILE)
    assert back.applied_ids == sources.applied_ids and back.counts == {3: 12} and back.next_epoch(3) == later + 1
    assert Sources.snapshot_inserted(tmp_path / SOURCES_FILE) == 12
    assert Sources.snapshot_inserted(tmp_path / "missing.json") == 0  # unknown: nothing may be pruned for it


def test_chunk_ids_applied_out_of_order_survive_a_save_and_the_epochs_follow_them(tmp_path):
    sources = Sources()
    assert sources.next_epoch(7) == 0 and sources.next_epoch(7) == 1  # a new source's first epoch is 0
    for seq in (0, 1, 4, 6):
        sources.applied(ChunkId(5, 0, seq), 2)
    assert sources.applied_ids[(5, 0)] == (1, {4, 6}) and sources.epochs[5] == 0 and sources.counts[5] == 8
    sources.save(tmp_path / SOURCES_FILE, 8)
    back = Sources.load(tmp_path / SOURCES_FILE)
    assert back.applied_ids == {(5, 0): (1, {4, 6})}
    assert [back.is_new(ChunkId(5, 0, k)) for k in range(8)] == [False, False, True, True, False, True, False, True]
    back.applied(ChunkId(5, 0, 5), 2)
    back.applied(ChunkId(5, 0, 3), 2)
    back.applied(ChunkId(5, 0, 2), 2)
    assert back.applied_ids[(5, 0)] == (6, set())
    fresh = Sources()
    fresh.applied(ChunkId(2, 0, 0), 1)
    assert fresh.epochs == {2: 0} and fresh.next_epoch(2) == 1
    assert fresh.next_epoch(2) == 2
    fresh.applied(ChunkId(2, 1, 0), 1)  # a late chunk of an older epoch does not hand that epoch out again
    assert fresh.next_epoch(2) == 3
    assert Sources.load(tmp_path / "none.json").applied_ids == {}  # a snapshot from before the log existed


def test_a_snapshot_with_no_checkpoint_kept_prunes_nothing(tmp_path):
    replay = restore([], tmp_path / "log")
    for i in range(3):
        replay.insert(ChunkId(0, 0, i), chunk(i, n=1))
        (tmp_path / f"c{i}").mkdir()
        replay.snapshot(tmp_path / f"c{i}" / REPLAY_FILE, [])
    assert [start for start, _ in replay.log.segments()] == [0, 1, 2]


def test_prune_keeps_every_segment_a_kept_snapshot_still_needs(tmp_path):
    log = ReplayLog(tmp_path / "log")
    for start in (0, 8, 16):
        log.start_segment()
        log.append(start, ChunkId(0, 0, start), chunk(start, n=8))
    log.close()
    log.prune(covered=8)  # the oldest kept snapshot holds 8 transitions
    assert [s for s, _ in log.segments()] == [8, 16]
    log.prune(covered=15)
    assert [s for s, _ in log.segments()] == [8, 16]  # 8..15 is not all in it
    log.prune(covered=16)
    assert [s for s, _ in log.segments()] == [16]  # the newest segment is never pruned

