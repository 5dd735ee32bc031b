"""The Ray runtime end to end, and resume (killed actors and drivers: test_faults.py)."""

import json
import math

import pyarrow.parquet as pq

import pytest

from afterstate_rl.cli import main
from conftest import applicable, as_sets
from afterstate_rl.run import RunConfig
from afterstate_rl.run.checkpoint import list_checkpoints
from afterstate_rl.replay.buffer import ReplayBuffer
from afterstate_rl.distributed.ray_runtime import RayRuntime
from afterstate_rl.run.tensorboard import read_scalars

RAY_TINY = {"runtime": "ray", "num_workers": 2, "chunk_size": 32, "sample_batches": 2, "publish_every": 20}



@pytest.mark.parametrize("env", ["Pendulum-v1", pytest.param("HalfCheetah-v5", marks=pytest.mark.slow)])
def test_as_sac_through_the_ray_runtime(env, tiny, ray_local, tmp_path):
    run = tmp_path / "run"
    args = ["train", "--algo", "as-sac", "--env", env, "--steps", "600", "--run-dir", str(run), "--runtime", "ray",
            "--num-workers", "2", *as_sets({**tiny, **RAY_TINY})]
    assert main(args) == 0
    rows = pq.read_table(run / "metrics.parquet").to_pylist()
    last = rows[-1]
    assert last["env_step"] >= 600 and last["eval_return"] is not None
    assert last["policy_updates"] > 0 and last["model_updates"] > 0 and last["critic_loss"] is not None
    # The limiter keeps both learners near 1 update (batch_size sampled transitions) per env step.
    for role in ("policy", "model"):
        assert last[f"{role}_samples_per_insert"] == pytest.approx(tiny["batch_size"], rel=0.5)
    # No policy update before a model with model_warmup updates was published; the lag is logged
    # (both bounds, reached with a model learner held back: the test after this one).
    config = RunConfig.from_flat({**tiny, **RAY_TINY, "algo": "as-sac"})
    assert config.ray_plan.model_warmup > 0
    assert all(r["model_updates"] >= config.ray_plan.model_warmup for r in rows if r["policy_updates"])
    assert any(r.get("model_lag_max") is not None for r in rows)
    assert all(0.0 <= last[k] <= 1.0 for k in ("policy_learner_busy_fraction", "workers_busy_fraction", "replay_busy_fraction"))
    events = read_scalars(run)  # the driver's metrics as TensorBoard events too, same names and steps
    for column in ("critic_loss", "model_lag_max", "replay_size", "eval_return"):
        assert [s for s, _ in events[column]] == [r["env_step"] for r in rows if r.get(column) is not None], column
    assert main(["eval", str(run), "--episodes", "2"]) == 0  # the checkpoint format is the local runtime's
    import torch

    state = torch.load(list_checkpoints(run)[-1] / "state.pt", weights_only=True)
    counters = state["agent"]["counters"]
    assert counters["model_updates"] >= last["model_updates"] > 0 and counters["policy_updates"] > 0
    for ckpt in list_checkpoints(run):  # name, counters and replay agree, though the workers go on while one is written
        held = torch.load(ckpt / "state.pt", weights_only=True)["runtime"]["env_step"]
        assert int(ckpt.name.removeprefix("step_")) == held == ReplayBuffer.load(ckpt / "replay.arrow").inserted
    # The evaluation of the final step is of the checkpoint's actor, not of an older publication.
    final = json.loads(sorted((run / "eval").glob("step_*.json"))[-1].read_text())
    assert final["actor_version"] == counters["policy_updates"]


@pytest.mark.slow  # a fault-tolerance run of half a minute
def test_resume_continues_with_the_replay_of_the_checkpoint(tiny, ray_local, tmp_path):
    run_dir = tmp_path / "run"
    first = RunConfig.from_flat(applicable({**tiny, **RAY_TINY, "algo": "td3", "total_steps": 500}))
    RayRuntime(first, run_dir).run()
    (ckpt,) = list_checkpoints(run_dir)[-1:]
    held = int(ckpt.name.removeprefix("step_"))
    resumed = RayRuntime(first.replace(total_steps=held + 400), run_dir, resume=True)
    assert resumed.env_step == held
    resumed.run()
    rows = pq.read_table(run_dir / "metrics.parquet").to_pylist()
    steps = [r["env_step"] for r in rows]
    assert steps == sorted(steps) and steps[-1] >= held + 400
    resumed_rows = [r for r in rows if r["env_step"] > held]
    assert min(r["replay_size"] for r in resumed_rows) > held  # started from the checkpoint's replay, not empty


def test_the_learned_reward_trains_in_the_model_learner_where_there_is_one():
    from afterstate_rl.distributed.learner_actors import reward_owner

    def owner(algo: str, env: str = "afterstate_rl/PaintGym-v0") -> str:
        return reward_owner(RunConfig.from_flat({"runtime": "ray", "algo": algo, "env": env}))

    assert owner("as-ddpg") == owner("as-td3") == "model"  # a LearnerActor for the model: D's step beside it
    assert owner("ddpg") == "policy"  # no model learner
    assert owner("mbpo", "Hopper-v5") == "policy"  # a data model's actor refits; it holds no per-update step


def test_paintgym_with_the_wgan_reward_through_the_ray_runtime(ray_local, tmp_path):
    """PaintGym's env runs inside the Ray env workers unchanged; the replay actor stores canvases
    once. The WGAN discriminator trains in the model learner, one step per model update (each on
    the batch relabelled with it, as in one process: test_paint_train); the policy learner
    relabels its batches with the target the model learner published; the checkpoint carries D
    where the local runtime keeps it, and the env workers pay rewards with its published target."""
    import torch

    from afterstate_rl.envs import task_kind

    run = tmp_path / "run"
    paint = {"canvas_size": 32, "dataset_limit": 48, "num_envs": 4, "max_episode_steps": 10, "batch_size": 16,
             "hidden_sizes": [32, 32], "buffer_size": 2000, "warmup_steps": 80, "eval_episodes": 4, "eval_interval": 240,
             "log_interval": 120, "checkpoint_interval": 240, "reward": "wgan", "wgan_target_tau": 0.05}
    args = ["train", "--algo", "as-ddpg", "--env", "afterstate_rl/PaintGym-v0", "--steps", "240", "--run-dir", str(run),
            "--runtime", "ray", "--num-workers", "2", "--no-progress", *as_sets({**paint, **RAY_TINY, "chunk_size": 16})]
    assert main(args) == 0
    last = pq.read_table(run / "metrics.parquet").to_pylist()[-1]
    assert last["env_step"] >= 240 and last["policy_updates"] > 0 and last["model_updates"] > 0
    assert last["replay_size"] == last["env_step"]
    assert last["wgan_distance"] is not None and last["wgan_penalty"] is not None
    # The policy's rewards came from a target D the model learner published (at its model
    # publications, every model_publish_every updates), not from an untrained copy of its own.
    assert 0 < last["policy_reward_version"] <= last["model_updates"]
    assert last["policy_reward_version"] % RunConfig.from_flat(RAY_TINY).ray.model_publish_every == 0
    state = torch.load(list_checkpoints(run)[-1] / "state.pt", weights_only=True)
    wgan = state["runtime"]["wgan"]
    assert wgan["updates"] == state["agent"]["counters"]["model_updates"] > 0  # D stepped once per model update
    assert "reward" not in state["agent"]
    moved = [not torch.equal(d, t) for d, t in zip(wgan["discriminator"].values(), wgan["target"].values())]
    assert any(moved)  # the target trails the online D
    record = json.loads(sorted((run / "eval").glob("step_*.json"))[-1].read_text())
    assert "relative_l2" in record and sorted((run / "eval").glob("step_*.png"))
    # The final evaluation scored the canvases with the checkpoint's discriminator, not an untrained one.
    kind = task_kind(RunConfig.from_flat({"env": "afterstate_rl/PaintGym-v0", **{k: v for k, v in paint.items() if k in (
        "canvas_size", "dataset_limit", "max_episode_steps", "reward", "wgan_target_tau")}}).task, 0)
    kind.learned_reward().load_state_dict(wgan)
    with torch.no_grad():
        targets = torch.from_numpy(kind.images.test[:4]).permute(0, 3, 1, 2).float() / 255.0
        real = kind.wgan.discriminator(targets, targets).mean()
    assert record["discriminator_target"] == pytest.approx(float(real), abs=1e-5)
    assert main(["eval", str(run), "--episodes", "2"]) == 0  # the checkpoint (canvas replay, D) reads back


def test_the_policy_learner_waits_for_the_model_warmup_and_never_outruns_the_lag_bound(ray_local, tmp_path):
    """A model learner slowed to a stop: the test publishes the models, so the policy learner's
    waits are reached. Before update p it needs a model of max(model_warmup, p − max_model_lag)
    updates: with model version v published it stops at exactly v + max_model_lag updates."""
    import time

    import numpy as np
    import ray

    from afterstate_rl.distributed.learner_actors import LearnerActor
    from afterstate_rl.distributed.replay_actor import ReplayActor
    from afterstate_rl.distributed.weight_store import WeightStore
    from afterstate_rl.envs import Chunk, task_kind
    from afterstate_rl.learners import make_model_learner

    config = RunConfig.from_flat({"runtime": "ray", "algo": "as-sac", "env": "Pendulum-v1", "rate_limiter": False,
                                  "warmup_steps": 16, "batch_size": 16, "hidden_sizes": [16], "model_hidden": 16,
                                  "sample_batches": 1, "max_model_lag": 8, "model_warmup_updates": 20, "publish_every": 1000})
    replay = ReplayActor.remote(config, ("policy",), str(tmp_path))
    rng = np.random.default_rng(0)
    rows = {"obs": rng.normal(size=(64, 3)).astype(np.float32), "action": rng.uniform(-1, 1, (64, 1)).astype(np.float32),
            "reward": rng.normal(size=64).astype(np.float32), "next_obs": rng.normal(size=(64, 3)).astype(np.float32),
            "terminated": np.zeros(64, np.float32)}
    ray.get(replay.insert.remote(Chunk(rows, lanes=1), (0, 0, 0)))
    store = WeightStore.remote()
    policy = LearnerActor.remote("policy", config, replay, store)
    running = policy.run.remote()
    kind = task_kind(config.task, 0)
    weights = make_model_learner(config.algo, kind.obs_shape, kind.act_dim, kind.spec).model.state_dict()

    def updates_after(expected: int, hold: float = 0.3) -> int:
        """The policy learner's update count `hold` seconds after it reached `expected` (60 s at most)."""
        deadline = time.monotonic() + 60
        while ray.get(policy.stats.remote())["updates"] < expected and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(hold)  # an unbounded learner makes hundreds of updates in this time
        return ray.get(policy.stats.remote())["updates"]

    assert updates_after(0) == 0  # no model published (the actor is up: stats answered)
    ray.get(store.publish.remote("model", 19, weights))
    assert updates_after(0) == 0  # one update short of the warm-up
    ray.get(store.publish.remote("model", 20, weights))
    assert updates_after(28) == 28  # 20 + max_model_lag
    ray.get(store.publish.remote("model", 30, weights))
    assert updates_after(38) == 38
    ray.get(policy.stop.remote())
    assert ray.get(running) == 38
    for actor in (policy, replay, store):
        ray.kill(actor, no_restart=True)


def log_chunk(start: int, n: int = 4):
    """n Pendulum transitions whose rows are told apart by `start`."""
    import numpy as np

    from afterstate_rl.envs import Chunk

    rows = {"obs": np.arange(start, start + n, dtype=np.float32)[:, None].repeat(3, 1),
            "action": np.full((n, 1), start, np.float32), "reward": np.arange(n, dtype=np.float32),
            "next_obs": np.zeros((n, 3), np.float32), "terminated": np.zeros(n, np.float32)}
    return Chunk(rows, lanes=2)


def test_a_replay_actor_restarted_on_its_folder_holds_every_insert_once(ray_local, tmp_path):
    """The write-ahead log through the actor itself: inserts, a kill, a new actor on the same folder
    (the log on its own: test_replay_log.py)."""
    import numpy as np
    import ray

    from afterstate_rl.distributed.replay_actor import ReplayActor

    config = RunConfig.from_flat({"runtime": "ray", "env": "Pendulum-v1", "rate_limiter": False, "buffer_size": 12, "num_envs": 4,
                                  "batch_size": 4, "warmup_steps": 4})
    first = ReplayActor.remote(config, ("policy",), str(tmp_path))
    epoch = ray.get(first.register.remote(0))["epoch"]
    for i in range(4):  # 16 transitions into a 12-row ring
        assert ray.get(first.insert.remote(log_chunk(4 * i), (0, epoch, i))) == 4 * (i + 1)
    _, held = ray.get(first.contents.remote(0))
    ray.kill(first, no_restart=True)

    second = ReplayActor.remote(config, ("policy",), str(tmp_path))
    stats = ray.get(second.stats.remote())
    assert stats["restored_inserted"] == 16 and stats["size"] == 12 and stats["inserted_by_source"] == {0: 16}
    _, rows = ray.get(second.contents.remote(0))
    for name in held:
        np.testing.assert_array_equal(rows[name], held[name])
    assert ray.get(second.insert.remote(log_chunk(12), (0, epoch, 3))) == 16  # a re-sent chunk is dropped
    assert ray.get(second.stats.remote())["duplicates_dropped"] == 1
    assert ray.get(second.register.remote(0))["epoch"] == epoch + 1  # a restarted worker numbers afresh
    ray.kill(second, no_restart=True)


class _Started(Exception):
    pass


def test_without_an_address_both_commands_start_a_local_instance_of_their_own(tiny, tmp_path, monkeypatch):
    """A cluster already running on this machine (`ray start`) is not joined: ray.init without an
    address would connect to it, and then refuse the num_cpus given."""
    import ray

    from afterstate_rl.sweep import Trial, run_sweep

    calls = []

    def init(**kwargs):
        calls.append(kwargs)
        raise _Started

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", init)
    config = RunConfig.from_flat(applicable({**tiny, "runtime": "ray", "algo": "sac", "total_steps": 300}))
    with pytest.raises(_Started):
        RayRuntime(config, tmp_path / "run").run()
    with pytest.raises(_Started):
        run_sweep([trial := Trial("t", tmp_path / "trial", str(tmp_path / "trial"), config.to_flat(), config, "new", 0)], tmp_path, jobs=1)
    assert [c["address"] for c in calls] == ["local", "local"]
    # --jobs 1: one trial at a time, and room for all that one Ray-runtime trial asks (driver and actors)
    asked = sum(b.get("CPU", 0.0) for b in trial.bundles())
    assert asked > 1 and calls[1]["num_cpus"] == math.ceil(asked)
