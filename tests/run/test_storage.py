"""Run storage through pyarrow.fs against a real S3-compatible server (moto's, on 127.0.0.1): a
run to s3://, its resume in a fresh local folder (another machine), the store's errors, and an
outage in the middle of a run."""

import json
import socket
import time

import pyarrow.fs as pafs
import pytest
import torch

from afterstate_rl.cli import main
from afterstate_rl.run import LocalRuntime, RunConfig
from afterstate_rl.run.checkpoint import list_checkpoints
from afterstate_rl.run.storage import RunStore, StorageError
from conftest import applicable, as_sets

moto_server = pytest.importorskip("moto.server")


def _serve() -> tuple[object, str]:
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    return server, f"http://{host}:{port}"


@pytest.fixture(scope="module")
def s3():
    server, endpoint = _serve()
    yield endpoint
    server.stop()


def _use(monkeypatch, endpoint: str, staging) -> None:
    for key, value in {"AWS_ACCESS_KEY_ID": "test-key-id", "AWS_SECRET_ACCESS_KEY": "test-secret", "AWS_DEFAULT_REGION": "us-east-1",
                       "AWS_ENDPOINT_URL": endpoint, "AFTERSTATE_STAGING": str(staging)}.items():
        monkeypatch.setenv(key, value)


def _bucket(endpoint: str, name: str) -> pafs.S3FileSystem:
    fs = pafs.S3FileSystem(endpoint_override=endpoint, region="us-east-1", allow_bucket_creation=True,
                           access_key="test-key-id", secret_key="test-secret")
    fs.create_dir(name)
    return fs


def _files(fs: pafs.S3FileSystem, root: str) -> set[str]:
    infos = fs.get_file_info(pafs.FileSelector(root, recursive=True))
    return {i.path[len(root) + 1:] for i in infos if i.type == pafs.FileType.File}


def _config(tiny, **changes) -> dict:
    return applicable({**tiny, "algo": "sac", "env": "Pendulum-v1", "total_steps": 240, "checkpoint_interval": 120, "eval_interval": 120,
                       "log_interval": 120, "warmup_steps": 60, "batch_size": 16, **changes})


def test_a_run_to_s3_resumes_from_it_on_another_machine(s3, tiny, tmp_path, monkeypatch, capsys):
    _use(monkeypatch, s3, tmp_path / "machine-a")
    fs = _bucket(s3, "runs-resume")
    uri = "s3://runs-resume/pendulum/sac-s0"
    args = ["train", "--algo", "sac", "--run-dir", uri, *as_sets(_config(tiny))]
    assert main(args) == 0
    stored = _files(fs, "runs-resume/pendulum/sac-s0")
    assert {"config.yaml", "metrics.parquet", "checkpoints/step_000000000240/state.pt",
            "checkpoints/step_000000000240/replay.arrow"} <= stored
    assert any(name.startswith("eval/step_") for name in stored) and ".lock" not in {n.split("/")[-1] for n in stored}
    with fs.open_input_stream("runs-resume/pendulum/sac-s0/config.yaml") as f:
        assert b"test-secret" not in f.read() and b"test-key-id" not in f.read()  # credentials stay in the environment
    assert main(["train", "--run-dir", uri, *as_sets(_config(tiny))]) == 1  # a second run to the same URI
    assert f"run store {uri} already holds a run; continue it with --resume {uri}" in capsys.readouterr().err

    # Machine B has none of machine A's files: the run comes from the store alone.
    _use(monkeypatch, s3, tmp_path / "machine-b")
    first_state = tmp_path / "machine-a" / "s3" / "runs-resume" / "pendulum" / "sac-s0" / "checkpoints" / "step_000000000240" / "state.pt"
    first = torch.load(first_state, weights_only=True)
    config = RunConfig.from_flat(_config(tiny, total_steps=360))
    resumed = LocalRuntime(config, uri, resume=True)
    assert resumed.run_dir == tmp_path / "machine-b" / "s3" / "runs-resume" / "pendulum" / "sac-s0"
    assert resumed.env_step == 240 and len(resumed.replay) == 240
    for name, tensor in resumed.agent.state_dict()["actor"].items():
        assert torch.equal(tensor, first["agent"]["actor"][name]), name
    resumed.run()
    stored = _files(fs, "runs-resume/pendulum/sac-s0")
    steps = sorted(n.split("/")[1] for n in stored if n.startswith("checkpoints/") and n.endswith("state.pt"))
    assert steps == ["step_000000000240", "step_000000000360"]  # the checkpoint the folder pruned is pruned in the store
    assert main(["eval", uri, "--episodes", "2"]) == 0
    assert "checkpoint_step_000000000360.json" in {n.split("/")[-1] for n in _files(fs, "runs-resume/pendulum/sac-s0")}


def test_a_store_that_cannot_be_used_is_one_line_naming_the_uri(s3, tiny, tmp_path, monkeypatch, capsys):
    _use(monkeypatch, s3, tmp_path / "staging")
    assert main(["train", "--algo", "sac", "--run-dir", "s3://no-such-bucket/run", *as_sets(_config(tiny))]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "run store s3://no-such-bucket/run" in err and "the bucket does not exist" in err
    assert main(["train", "--resume", "s3://no-such-bucket/run"]) == 1
    assert "the bucket does not exist" in capsys.readouterr().err
    _bucket(s3, "empty-bucket")
    assert main(["train", "--resume", "s3://empty-bucket/run"]) == 1
    assert "run store s3://empty-bucket/run holds no run" in capsys.readouterr().err
    with socket.socket() as sock:  # a port nothing listens on
        sock.bind(("127.0.0.1", 0))
        closed = sock.getsockname()[1]
    monkeypatch.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{closed}")
    start = time.monotonic()
    assert main(["train", "--algo", "sac", "--run-dir", "s3://any/run", *as_sets(_config(tiny))]) == 1
    assert time.monotonic() - start < 120  # bounded retries, not a hang
    assert "run store s3://any/run" in capsys.readouterr().err
    assert not (tmp_path / "staging").exists()  # nothing was written before the store answered


def test_an_outage_mid_run_stops_it_with_everything_in_the_local_copy(tiny, tmp_path, monkeypatch):
    server, endpoint = _serve()
    _use(monkeypatch, endpoint, tmp_path / "staging")
    _bucket(endpoint, "runs-outage")
    uri = "s3://runs-outage/run"
    runtime = LocalRuntime(RunConfig.from_flat(_config(tiny, total_steps=360)), uri)
    push = runtime.run_store.push

    def push_then_outage() -> int:
        uploaded = push()
        if "checkpoints/step_000000000120/state.pt" in runtime.run_store.pushed:
            server.stop()  # the store goes away after it took the checkpoint of step 120
        return uploaded

    runtime.run_store.push = push_then_outage
    with pytest.raises(StorageError) as failure:
        runtime.run()
    message = str(failure.value)
    assert f"run store {uri}" in message and "failed 3 times" in message
    assert f"--resume {uri}" in message and "step_000000000240" in message
    local = runtime.run_dir
    assert [p.name for p in list_checkpoints(local)] == ["step_000000000120", "step_000000000240"]

    # The store comes back empty (a new server): the local copy is newer, so the run goes on from it and is pushed.
    server, endpoint = _serve()
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", endpoint)
        fs = _bucket(endpoint, "runs-outage")
        resumed = LocalRuntime(RunConfig.from_flat(_config(tiny, total_steps=360)), uri, resume=True)
        assert resumed.env_step == 240 and len(resumed.replay) == 240  # nothing the run had done is lost
        resumed.run()
        assert "checkpoints/step_000000000360/state.pt" in _files(fs, "runs-outage/run")
        rows = json.loads(json.dumps([r["env_step"] for r in resumed.metrics.rows]))
        assert rows[-1] == 360
    finally:
        server.stop()


def test_store_uris_and_paths():
    from afterstate_rl.run.storage import is_store_uri, local_path

    assert is_store_uri("s3://bucket/prefix") and is_store_uri("gs://bucket/run")
    assert not is_store_uri("runs/a") and not is_store_uri("/abs/run") and not is_store_uri("file:///tmp/run")
    assert not is_store_uri("C:/runs/a")  # a drive letter is not a scheme
    assert str(local_path("file:///tmp/run%20a")) == "/tmp/run a"
    with pytest.raises(StorageError, match="run store nosuchscheme://x"):
        RunStore("nosuchscheme://x/y")


@pytest.mark.slow  # starts Ray
@pytest.mark.parametrize("shards", [1, 2])
def test_a_ray_run_to_s3_carries_its_replay_log_and_resumes_from_the_store(shards, s3, tiny, ray_local, tmp_path, monkeypatch):
    """The replay actors' write-ahead logs and the learners' newest states are in the store with
    the checkpoint; a resume elsewhere restores the replay the checkpoint holds (every shard's)."""
    from afterstate_rl.distributed.ray_runtime import RayRuntime

    _use(monkeypatch, s3, tmp_path / "machine-a")
    fs = _bucket(s3, f"runs-ray-{shards}")
    uri = f"s3://runs-ray-{shards}/as-sac"
    ray_keys = {"runtime": "ray", "num_workers": 2, "chunk_size": 32, "sample_batches": 2, "publish_every": 20, "replay_shards": shards}
    config = RunConfig.from_flat(applicable({**_config(tiny, algo="as-sac", total_steps=480, checkpoint_interval=240), **ray_keys}))
    RayRuntime(config, uri).run()
    stored = _files(fs, f"runs-ray-{shards}/as-sac")
    logs = ["replay_log/from_"] if shards == 1 else [f"replay_log/shard_{k}/from_" for k in range(shards)]
    assert all(any(n.startswith(log) for n in stored) for log in logs) and any(n.startswith("learner_state/") for n in stored)
    snapshots = ["replay.arrow"] if shards == 1 else [f"shard_{k}/replay.arrow" for k in range(shards)]
    assert all(any(n.startswith("checkpoints/step_") and n.endswith(snapshot) for n in stored) for snapshot in snapshots)
    assert "events.jsonl" in stored
    newest = max(n.split("/")[1] for n in stored if n.startswith("checkpoints/step_") and n.endswith("state.pt"))
    _use(monkeypatch, s3, tmp_path / "machine-b")
    held = int(newest.removeprefix("step_"))
    resumed = RayRuntime(config.replace(total_steps=held + 240), uri, resume=True)
    assert resumed.env_step == held
    resumed.run()
    assert resumed.env_step >= held + 240


def test_a_report_reads_the_runs_a_store_holds(s3, tiny, tmp_path, monkeypatch):
    import tarfile

    _use(monkeypatch, s3, tmp_path / "machine-a")
    _bucket(s3, "runs-report")
    for seed in (0, 1):
        assert main(["train", "--algo", "sac", "--run-dir", f"s3://runs-report/sweep/sac-s{seed}", *as_sets(_config(tiny, seed=seed))]) == 0
    assert main(["report", str(tmp_path / "machine-a" / "s3" / "runs-report" / "sweep"), "--out", str(tmp_path / "local")]) == 0

    _use(monkeypatch, s3, tmp_path / "machine-b")  # another machine: the store alone
    assert main(["report", "s3://runs-report/sweep", "--out", str(tmp_path / "stored")]) == 0
    table = (tmp_path / "stored" / "table.md").read_text()
    assert "Pendulum-v1" in table and table == (tmp_path / "local" / "table.md").read_text()
    assert not (tmp_path / "machine-b").exists()  # read into a temporary folder, not a run's local copy

    assert main(["report", "s3://runs-report/sweep/sac-s1", "--archive", str(tmp_path / "one.tar.gz")]) == 0
    with tarfile.open(tmp_path / "one.tar.gz") as tar:
        names = tar.getnames()
    assert "sac-s1/config.yaml" in names and "sac-s1/metrics.parquet" in names and not any("checkpoints" in n for n in names)
    assert main(["report", "s3://runs-report/nothing-here", "--out", str(tmp_path / "none")]) == 2  # no run there: one line



def test_a_sweep_to_s3_continues_from_the_store_on_another_machine(s3, tiny, tmp_path, monkeypatch, capsys):
    _use(monkeypatch, s3, tmp_path / "machine-a")
    fs = _bucket(s3, "sweeps")
    out = "s3://sweeps/pendulum"
    keys = {k: v for k, v in _config(tiny).items() if k not in ("algo", "env", "total_steps")}
    sweep = ["sweep", "--algo", "sac", "--env", "Pendulum-v1", "--seeds", "2", "--out", out, "--jobs", "2", *as_sets(keys)]
    assert main([*sweep, "--steps", "120"]) == 0
    for seed in (0, 1):
        assert {"config.yaml", "metrics.parquet", "checkpoints/step_000000000120/state.pt"} <= _files(fs, f"sweeps/pendulum/sac-Pendulum-v1-s{seed}")
    assert (tmp_path / "machine-a" / "s3" / "sweeps" / "pendulum" / "sweep.jsonl").is_file()  # the journal: where the sweep ran

    # Machine B has none of A's files: the states come from the store, and the runs continue from it.
    _use(monkeypatch, s3, tmp_path / "machine-b")
    capsys.readouterr()
    assert main([*sweep, "--steps", "120", "--dry-run"]) == 0
    assert "2 runs: 2 done (skipped), 0 to resume, 0 to start" in capsys.readouterr().out
    fs.delete_dir_contents("sweeps/pendulum/sac-Pendulum-v1-s1/checkpoints")  # as a run killed before its first checkpoint
    assert main([*sweep, "--steps", "240", "--dry-run"]) == 0
    listing = capsys.readouterr().out
    assert "sac-Pendulum-v1-s0: resume at step 120 of 240" in listing and "sac-Pendulum-v1-s1: restart of 240" in listing
    assert main([*sweep, "--steps", "240"]) == 0
    stored = {seed: _files(fs, f"sweeps/pendulum/sac-Pendulum-v1-s{seed}") for seed in (0, 1)}
    assert "checkpoints/step_000000000240/state.pt" in stored[0] and "checkpoints/step_000000000240/state.pt" in stored[1]
    assert "checkpoints/step_000000000120/state.pt" in stored[0]  # resumed: its first half is still there
    assert "checkpoints/step_000000000120/state.pt" in stored[1]  # started again: it has both checkpoints of its own
    with fs.open_input_file("sweeps/pendulum/sac-Pendulum-v1-s0/metrics.parquet") as f:
        import pyarrow.parquet as pq

        steps = pq.read_table(f).column("env_step").to_pylist()
    assert steps[0] <= 120 < steps[-1] == 240  # one run's metrics, continued
