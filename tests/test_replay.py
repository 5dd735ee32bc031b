import numpy as np
import pytest
import torch

from afterstate_rl.distributed.replay import ReplayBuffer, ReplayError, transition_fields
from afterstate_rl.envs import Chunk
from afterstate_rl.learners import Batch, BatchError


def rows(n: int, start: int, obs_dim: int = 3) -> dict:
    base = np.arange(start, start + n, dtype=np.float32)
    return {"obs": np.repeat(base[:, None], obs_dim, 1), "action": base[:, None] / 100, "reward": base,
            "next_obs": np.repeat(base[:, None] + 1, obs_dim, 1), "terminated": (base % 2).astype(np.float32)}


def test_ring_overwrites_oldest():
    buf = ReplayBuffer(5, transition_fields(3, 1))
    buf.add(Chunk(rows(3, 0), lanes=1))
    buf.add(Chunk(rows(4, 3), lanes=1))
    assert len(buf) == 5 and buf.inserted == 7
    assert sorted(buf._data["reward"].tolist()) == [2, 3, 4, 5, 6]


def test_sample_returns_stored_rows():
    buf = ReplayBuffer(100, transition_fields(3, 1))
    buf.add(Chunk(rows(10, 0), lanes=1))
    batch = buf.sample(64, np.random.default_rng(0))
    assert isinstance(batch, Batch) and batch.obs.shape == (64, 3) and batch.reward.shape == (64,)
    assert np.all(batch.next_obs[:, 0] == batch.reward + 1)  # rows stay aligned across fields
    assert set(batch.reward.tolist()) <= set(range(10))
    stacked = buf.sample(8, np.random.default_rng(0), num_batches=3)
    assert stacked.obs.shape == (3, 8, 3) and [b.obs.shape for b in stacked.unstack()] == [(8, 3)] * 3
    tensors = batch.to("cpu")
    assert isinstance(tensors.obs, torch.Tensor) and torch.equal(tensors.reward, torch.from_numpy(batch.reward))


def test_ring_add_wraps_in_order():
    buf = ReplayBuffer(5, transition_fields(3, 1))
    buf.add(Chunk(rows(4, 0), lanes=1))
    buf.add(Chunk(rows(3, 4), lanes=1))  # rows 4 and 5 wrap around to slots 4 and 0, 1
    assert buf._data["reward"].tolist() == [5, 6, 2, 3, 4] and buf._next == 2
    buf.add(Chunk(rows(12, 7), lanes=1))  # more than the capacity: only the newest 5 survive
    assert sorted(buf._data["reward"].tolist()) == [14, 15, 16, 17, 18] and buf.inserted == 19


def test_a_batch_missing_a_field_is_refused():
    with pytest.raises(BatchError, match="missing: terminated"):
        Batch.from_mapping({k: np.zeros(2) for k in ("obs", "action", "reward", "next_obs")})


def test_snapshot_round_trip(tmp_path):
    buf = ReplayBuffer(8, transition_fields(3, 1))
    buf.add(Chunk(rows(6, 0), lanes=1))
    buf.add(Chunk(rows(5, 6), lanes=1))  # wrapped
    buf.save(tmp_path / "r.arrow")
    back = ReplayBuffer.load(tmp_path / "r.arrow")
    assert back.same_contents(buf) and back.inserted == buf.inserted
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    assert all(np.array_equal(a, b) for a, b in zip(buf.sample_rows(16, rng_a).values(), back.sample_rows(16, rng_b).values()))


def test_corrupt_snapshot_is_reported(tmp_path):
    buf = ReplayBuffer(8, transition_fields(3, 1))
    buf.add(Chunk(rows(6, 0), lanes=1))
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
        buf.add(Chunk(bad, lanes=1))
    with pytest.raises(ReplayError, match="fields"):
        buf.add(Chunk({"obs": np.zeros((2, 3), np.float32)}, lanes=1))
    assert len(buf) == 0


@pytest.mark.parametrize("added", [5, 10])
def test_sampling_reaches_every_stored_row_and_no_other(added):
    """Partly filled (5 rows of 8) or wrapped (10 inserted, rows 2-9 kept): the first and last
    stored rows are drawn, empty and overwritten ones never are."""
    buf = ReplayBuffer(8, transition_fields(3, 1))
    for start in range(0, added, 5):
        buf.add(Chunk(rows(5, start), lanes=1))
    kept = set(range(max(0, added - 8), added))
    drawn = set(buf.sample(2000, np.random.default_rng(0)).reward.astype(int).tolist())
    assert drawn == kept
    stacked = buf.sample(500, np.random.default_rng(1), num_batches=4)
    assert set(stacked.reward.astype(int).ravel().tolist()) == kept
    assert sorted(buf.contents()["reward"].astype(int).tolist()) == sorted(kept)
