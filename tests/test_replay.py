import numpy as np
import pytest

from afterstate_rl.distributed.replay import ReplayBuffer, ReplayError, transition_fields


def rows(n: int, start: int, obs_dim: int = 3) -> dict:
    base = np.arange(start, start + n, dtype=np.float32)
    return {"obs": np.repeat(base[:, None], obs_dim, 1), "action": base[:, None] / 100, "reward": base,
            "next_obs": np.repeat(base[:, None] + 1, obs_dim, 1), "terminated": (base % 2).astype(np.float32)}


def test_ring_overwrites_oldest():
    buf = ReplayBuffer(5, transition_fields(3, 1))
    buf.add(rows(3, 0))
    buf.add(rows(4, 3))
    assert len(buf) == 5 and buf.inserted == 7
    assert sorted(buf._data["reward"].tolist()) == [2, 3, 4, 5, 6]


def test_sample_returns_stored_rows():
    buf = ReplayBuffer(100, transition_fields(3, 1))
    buf.add(rows(10, 0))
    batch = buf.sample(64, np.random.default_rng(0))
    assert batch["obs"].shape == (64, 3) and batch["reward"].shape == (64,)
    assert np.all(batch["next_obs"][:, 0] == batch["reward"] + 1)  # rows stay aligned across fields
    assert set(batch["reward"].tolist()) <= set(range(10))


def test_snapshot_round_trip(tmp_path):
    buf = ReplayBuffer(8, transition_fields(3, 1))
    buf.add(rows(6, 0))
    buf.add(rows(5, 6))  # wrapped
    buf.save(tmp_path / "r.arrow")
    back = ReplayBuffer.load(tmp_path / "r.arrow")
    assert back.same_contents(buf) and back.inserted == buf.inserted
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    assert all(np.array_equal(a, b) for a, b in zip(buf.sample(16, rng_a).values(), back.sample(16, rng_b).values()))


def test_corrupt_snapshot_is_reported(tmp_path):
    buf = ReplayBuffer(8, transition_fields(3, 1))
    buf.add(rows(6, 0))
    path = tmp_path / "r.arrow"
    buf.save(path)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ReplayError, match="r.arrow"):
        ReplayBuffer.load(path)


def test_bad_rows_are_rejected():
    buf = ReplayBuffer(8, transition_fields(3, 1))
    bad = rows(2, 0)
    bad["obs"] = np.zeros((2, 4), np.float32)
    with pytest.raises(ReplayError, match="obs"):
        buf.add(bad)
    with pytest.raises(ReplayError, match="fields"):
        buf.add({"obs": np.zeros((2, 3), np.float32)})
    assert len(buf) == 0
