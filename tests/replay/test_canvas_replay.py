import numpy as np
import pytest

from afterstate_rl.replay.canvas import CanvasReplay
from afterstate_rl.replay.buffer import ReplayError

SHAPE = (4, 4, 3)
ACT = 2
TARGETS = np.random.default_rng(123).integers(0, 256, (10, *SHAPE), dtype=np.uint8)


class Reference:
    """Every transition ever inserted, in full; a row's reward is its insertion number."""

    def __init__(self) -> None:
        self.rows: dict[str, list[np.ndarray]] = {}
        self.count = 0

    def stamp(self, rows: dict) -> dict:
        n = len(rows["canvas"])
        rows["reward"] = np.arange(self.count, self.count + n, dtype=np.float32)
        self.count += n
        for k, v in rows.items():
            self.rows.setdefault(k, []).append(v.copy())
        return rows

    def check(self, buf: CanvasReplay, rng: np.random.Generator) -> None:
        """The buffer holds exactly the newest len(buf) transitions and returns them unchanged."""
        assert 0 < len(buf) <= buf.capacity and buf.inserted == self.count
        full = {k: np.concatenate(v) for k, v in self.rows.items()}
        batch = buf.sample_rows(4 * len(buf), rng)
        ids = batch["reward"].astype(np.int64)
        assert ids.min() >= self.count - len(buf) and ids.max() < self.count
        for k in ("canvas", "next_canvas", "target_index", "step", "action", "terminated"):
            assert np.array_equal(batch[k], full[k][ids]), k
        assert np.array_equal(batch["target"], TARGETS[full["target_index"][ids]])
        assert batch["canvas"].dtype == np.uint8 and batch["canvas"].shape == (4 * len(buf), *SHAPE)


class Lanes:
    """`lanes` env lanes of one producer: episodes of `length` steps ending by truncation, after which
    the lane's next row has step 0, a fresh random canvas and a new target. Lanes start staggered."""

    def __init__(self, lanes: int, length: int, seed: int) -> None:
        self.rng, self.lanes, self.length = np.random.default_rng(seed), lanes, length
        self.canvas = self.rng.integers(0, 256, (lanes, *SHAPE), dtype=np.uint8)
        self.t = np.arange(lanes) % length
        self.target = self.rng.integers(0, len(TARGETS), lanes)

    def chunk(self, steps: int) -> dict:
        out = {k: [] for k in ("canvas", "next_canvas", "target_index", "step")}
        for _ in range(steps):
            nxt = self.rng.integers(0, 256, (self.lanes, *SHAPE), dtype=np.uint8)
            for k, v in zip(out, (self.canvas, nxt, self.target, self.t)):
                out[k].append(v.copy())
            done = self.t + 1 == self.length
            fresh = self.rng.integers(0, 256, (self.lanes, *SHAPE), dtype=np.uint8)
            self.canvas = np.where(done[:, None, None, None], fresh, nxt)
            self.target = np.where(done, self.rng.integers(0, len(TARGETS), self.lanes), self.target)
            self.t = np.where(done, 0, self.t + 1)
        rows = {k: np.concatenate(v) for k, v in out.items()}  # time-major: row k is lane k % lanes
        n = len(rows["step"])
        rows["action"] = self.rng.random((n, ACT), dtype=np.float32)
        rows["terminated"] = np.zeros(n, np.float32)
        rows["reward"] = np.zeros(n, np.float32)
        return rows


def step0_rows(ref: Reference) -> int:
    return int(sum((s == 0).sum() for s in ref.rows["step"]))


def test_one_source_wraps_both_rings_and_reuses_every_frame():
    buf = CanvasReplay(200, SHAPE, ACT, TARGETS, max_lanes=4, episode_steps=7)
    ref, env, rng = Reference(), Lanes(3, 7, seed=0), np.random.default_rng(0)
    for i in range(100):
        buf.add_rows(ref.stamp(env.chunk(1 + i % 5)), lanes=3)
        ref.check(buf, rng)
    assert ref.count > 3 * buf.num_frames  # both rings wrapped several times
    assert len(buf) == buf.capacity  # episodes as long as the ring was sized for: nothing dropped early
    # one frame per transition, plus a canvas per episode start and per lane that began mid-episode
    assert buf.frames_written == ref.count + step0_rows(ref) + 2


def test_two_interleaved_sources():
    buf = CanvasReplay(300, SHAPE, ACT, TARGETS, max_lanes=8, episode_steps=5)
    ref, rng = Reference(), np.random.default_rng(1)
    envs = {0: Lanes(2, 5, seed=1), 7: Lanes(3, 9, seed=2)}
    for i in range(150):
        source = 0 if i % 3 else 7
        env = envs[source]
        buf.add_rows(ref.stamp(env.chunk(1 + i % 4)), lanes=env.lanes, source=source)
        ref.check(buf, rng)
    assert ref.count > 2 * buf.num_frames
    assert buf.frames_written < 1.3 * ref.count  # canvases are shared across chunks and sources


def test_short_episodes_and_huge_adds_never_return_overwritten_frames():
    # sized for 50-step episodes but fed 1- and 2-step ones: frames outrun transitions, so the
    # buffer must drop its oldest rows early rather than hand out recycled canvases
    buf = CanvasReplay(120, SHAPE, ACT, TARGETS, max_lanes=4, episode_steps=50)
    ref, rng = Reference(), np.random.default_rng(2)
    for source, (length, steps) in enumerate(((1, 10), (2, 7), (1, 40), (3, 3), (2, 40), (1, 30))):
        env = Lanes(4, length, seed=source)
        for _ in range(6):
            buf.add_rows(ref.stamp(env.chunk(steps)), lanes=4, source=source)
            ref.check(buf, rng)
    assert ref.count > buf.capacity + buf.num_frames


def test_broken_continuity_stores_the_rows_own_canvas():
    buf = CanvasReplay(50, SHAPE, ACT, TARGETS, max_lanes=4)
    ref, rng, env = Reference(), np.random.default_rng(3), Lanes(2, 20, seed=3)
    buf.add_rows(ref.stamp(env.chunk(3)), lanes=2)
    gap = env.chunk(3)  # the lanes skip steps before the chunk and inside it (rows 4, 5: vector step 2)
    gap["step"] = gap["step"] + np.array([5, 5, 5, 5, 9, 9])
    gap["canvas"][[0, 1, 4, 5]] = 255 - gap["canvas"][[0, 1, 4, 5]]  # so their canvases are new ones
    buf.add_rows(ref.stamp(gap), lanes=2)
    ref.check(buf, rng)
    idle, busy = Lanes(2, 20, seed=5), Lanes(4, 20, seed=6)
    buf.add_rows(ref.stamp(idle.chunk(2)), lanes=2, source=2)
    for _ in range(30):  # source 2 pauses while source 1 writes more frames than the ring holds ...
        buf.add_rows(ref.stamp(busy.chunk(1)), lanes=4, source=1)
    buf.add_rows(ref.stamp(idle.chunk(2)), lanes=2, source=2)  # ... so its lanes' canvases are written again
    ref.check(buf, rng)
    other = Lanes(4, 20, seed=4)  # the same source now has 4 lanes: no reuse across the change
    buf.add_rows(ref.stamp(other.chunk(2)), lanes=4)
    ref.check(buf, rng)


def test_bytes_per_transition_and_capacity_for_bytes():
    canvas = 64 * 64 * 3
    targets = np.zeros((3, 64, 64, 3), np.uint8)
    buf = CanvasReplay(50_000, (64, 64, 3), 13, targets, max_lanes=256, episode_steps=50)  # np.empty: untouched
    small = 8 * 4 + 4 * 13 + 8
    assert canvas <= buf.bytes_per_transition <= 1.1 * canvas + small
    budget = 64 << 20
    c = CanvasReplay.capacity_for_bytes(budget, (64, 64, 3), 13, episode_steps=50, max_lanes=16)
    fits = CanvasReplay(c, (64, 64, 3), 13, targets, max_lanes=16, episode_steps=50)
    over = CanvasReplay(c + 1, (64, 64, 3), 13, targets, max_lanes=16, episode_steps=50)
    assert c * fits.bytes_per_transition <= budget < (c + 1) * over.bytes_per_transition
    gib16 = 16 << 30
    c64 = CanvasReplay.capacity_for_bytes(gib16, (64, 64, 3), 13, episode_steps=50)
    c128 = CanvasReplay.capacity_for_bytes(gib16, (128, 128, 3), 13, episode_steps=50)
    for c, frame in ((c64, canvas), (c128, 4 * canvas)):
        per_row = frame * 1.02 + small  # the large-capacity limit of bytes_per_transition
        assert gib16 / per_row * 0.98 < c < gib16 / per_row
    assert 1_300_000 < c64 < 1_400_000 and 3.9 < c64 / c128 < 4.1


def test_snapshot_round_trip_and_continue(tmp_path):
    buf = CanvasReplay(90, SHAPE, ACT, TARGETS, max_lanes=8, episode_steps=6)
    ref, env = Reference(), Lanes(3, 6, seed=5)
    for i in range(25):
        buf.add_rows(ref.stamp(env.chunk(1 + i % 3)), lanes=3)
    buf.add_rows(ref.stamp(Lanes(2, 4, seed=6).chunk(3)), lanes=2, source=1)
    buf.save(tmp_path / "c.arrow")
    back = CanvasReplay.load(tmp_path / "c.arrow", TARGETS)
    assert back.same_contents(buf) and back.inserted == buf.inserted
    a, b = buf.sample_rows(32, np.random.default_rng(9)), back.sample_rows(32, np.random.default_rng(9))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    written = back.frames_written
    rows = ref.stamp(env.chunk(4))
    back.add_rows({k: v.copy() for k, v in rows.items()}, lanes=3)
    buf.add_rows(rows, lanes=3)
    assert back.frames_written - written == 12 + (rows["step"] == 0).sum()  # lane frames reused after load
    assert back.same_contents(buf)
    ref.check(back, np.random.default_rng(10))
    buf.add_rows(ref.stamp(env.chunk(1)), lanes=3)
    assert not back.same_contents(buf)


def test_bad_snapshots_are_reported(tmp_path):
    buf = CanvasReplay(20, SHAPE, ACT, TARGETS, max_lanes=2)
    buf.add_rows(Reference().stamp(Lanes(2, 5, seed=7).chunk(4)), lanes=2)
    path = tmp_path / "c.arrow"
    buf.save(path)
    with pytest.raises(ReplayError, match="10 targets"):
        CanvasReplay.load(path, TARGETS[:9])
    with pytest.raises(ReplayError, match="shape"):
        CanvasReplay.load(path, np.zeros((10, 8, 8, 3), np.uint8))
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(ReplayError, match="c.arrow"):
        CanvasReplay.load(path, TARGETS)
    with pytest.raises(ReplayError, match="missing.arrow"):
        CanvasReplay.load(tmp_path / "missing.arrow", TARGETS)


def test_bad_rows_are_rejected():
    buf = CanvasReplay(20, SHAPE, ACT, TARGETS, max_lanes=2)
    good = Lanes(2, 5, seed=8).chunk(2)
    cases = {"canvas": np.zeros((4, 4, 5, 3), np.uint8), "next_canvas": np.zeros((4, *SHAPE), np.float32),
             "action": np.zeros((4, 3), np.float32), "step": np.zeros(4, np.float32),
             "target_index": np.full(4, 10), "reward": np.zeros(3, np.float32)}
    for field, value in cases.items():
        with pytest.raises(ReplayError, match=f"'{field}'.*expected.*got"):
            buf.add_rows({**good, field: value}, lanes=2)
    with pytest.raises(ReplayError, match="fields"):
        buf.add_rows({k: v for k, v in good.items() if k != "terminated"}, lanes=2)
    with pytest.raises(ReplayError, match="lanes"):
        buf.add_rows(good, lanes=3)
    with pytest.raises(ReplayError, match="empty"):
        buf.sample_rows(4, np.random.default_rng(0))
    assert len(buf) == 0 and buf.frames_written == 0
