import numpy as np
import pytest
import torch

from afterstate_rl.replay.buffer import ReplayBuffer, ReplayError, transition_fields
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


def test_same_contents_tells_apart_data_size_ring_position_and_capacity():
    def filled(capacity=8, n=6, start=0):
        buf = ReplayBuffer(capacity, transition_fields(3, 1))
        buf.add(Chunk(rows(n, start), lanes=1))
        return buf

    assert filled().same_contents(filled())
    assert not filled().same_contents(filled(start=1))  # same shape, other rows
    assert not filled().same_contents(filled(n=5))
    assert not filled().same_contents(filled(capacity=9))
    wrapped, other = filled(n=8), filled(n=8)
    other._next = 3  # same rows and size, another ring position
    assert not wrapped.same_contents(other)
    narrow = ReplayBuffer(8, transition_fields(2, 1))
    narrow.add(Chunk(rows(6, 0, obs_dim=2), lanes=1))
    assert not filled().same_contents(narrow)


def test_a_one_row_replay_samples_it_and_an_empty_one_says_so():
    buf = ReplayBuffer(4, transition_fields(3, 1))
    with pytest.raises(ReplayError, match="^cannot sample from an empty replay buffer$"):
        buf.sample(2, np.random.default_rng(0))
    buf.add(Chunk(rows(1, 7), lanes=1))
    assert buf.sample(3, np.random.default_rng(0)).reward.tolist() == [7.0, 7.0, 7.0]


def test_a_snapshot_of_other_fields_or_a_wrong_header_is_refused_naming_it(tmp_path):
    import json

    import pyarrow as pa

    buf = ReplayBuffer(8, transition_fields(3, 1))
    buf.add(Chunk(rows(6, 0), lanes=1))
    path = tmp_path / "r.arrow"
    buf.save(path)
    from afterstate_rl.envs import VectorStorage

    with pytest.raises(ReplayError, match=r"r.arrow stores the fields .* this task stores"):
        ReplayBuffer.load(path, VectorStorage(transition_fields(4, 1)))
    with pa.memory_map(str(path), "r") as source:
        table = pa.ipc.open_file(source).read_all()
    meta = json.loads(table.schema.metadata[b"afterstate_replay"])
    meta["size"] = 5
    bad = tmp_path / "bad.arrow"
    table = table.replace_schema_metadata({"afterstate_replay": json.dumps(meta)})
    with pa.OSFile(str(bad), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
        writer.write_table(table)
    with pytest.raises(ReplayError, match=r"bad.arrow holds 6 rows, its header says 5"):
        ReplayBuffer.load(bad)
