"""An algorithm of one's own, added from this file alone: SAC with a fixed temperature, whose α is
a key of its own (`fixed_alpha`). Registered here, it trains on both runtimes, is listed by
`--help`, is refused the keys it does not read, sweeps and gets a report label (the sweep and
Ray runs are slow tests) — through the
registry (learners.algorithms), with no other file of the package knowing it."""

import math
import os
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch

from afterstate_rl.cli import _parser, _train_config, main
from afterstate_rl.run.checkpoint import latest_checkpoint
from afterstate_rl.run.config import ConfigError, RunConfig
from afterstate_rl.report import algo_family, variant_label, write_report
from afterstate_rl.sweep import Grid, plan_sweep, run_sweep
from afterstate_rl.learners.algorithms import AlgorithmSpec, register
from afterstate_rl.learners.algorithms.spec import ACTOR_KEYS, plain_label
from afterstate_rl.learners.policy_learner import SACRule

TESTS = Path(__file__).resolve().parent
NAME = f"{__name__}:sac-fixed-alpha"  # `module:name`: every process of a run imports this module first
TINY = ["--steps", "300", "--set", "warmup_steps=100", "--set", "batch_size=32", "--set", "hidden_sizes=[32,32]",
        "--set", "eval_interval=300", "--set", "eval_episodes=1", "--set", "log_interval=100", "--no-progress"]


class FixedTemperatureRule(SACRule):
    """SAC's rule with α held at `fixed_alpha` (the first SAC's form): no temperature step."""

    def __init__(self, config, actor, log_alpha, act_dim):
        super().__init__(config, actor, log_alpha, act_dim)
        with torch.no_grad():
            log_alpha.fill_(math.log(config.option("fixed_alpha")))

    def after_actor_step(self, log_prob, metrics):
        metrics["alpha"] = self.log_alpha.detach().exp()


SPEC = register(AlgorithmSpec("sac-fixed-alpha", "sac", "SAC with a fixed temperature", ACTOR_KEYS, plain_label,
                              rule=FixedTemperatureRule, stochastic_actor=True, options={"fixed_alpha": 0.2}))


def test_it_trains_on_the_local_runtime_with_its_own_key(tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--algo", NAME, "--env", "Pendulum-v1", "--run-dir", str(run), "--set", "fixed_alpha=0.05", *TINY]) == 0
    rows = pq.read_table(run / "metrics.parquet").to_pylist()
    logged = [r["alpha"] for r in rows if r.get("alpha") is not None]
    assert rows[-1]["updates"] > 0 and logged and logged == pytest.approx([0.05] * len(logged))  # SAC's would move
    ckpt = latest_checkpoint(run, {"algo": NAME}, None)
    assert ckpt.agent["log_alpha"].item() == pytest.approx(math.log(0.05))
    # config.yaml holds its key, so eval and resume read the same agent
    assert RunConfig.from_flat({"algo": NAME, "fixed_alpha": 0.05}).algo.option("fixed_alpha") == 0.05
    assert main(["train", "--resume", str(run), "--steps", "400", "--no-progress"]) == 0
    assert latest_checkpoint(run, {"algo": NAME}, None).agent["log_alpha"].item() == pytest.approx(math.log(0.05))


def test_it_is_listed_refused_what_it_does_not_read_and_its_key_is_its_own():
    assert "sac-fixed-alpha" in _parser().format_help()
    with pytest.raises(ConfigError, match=r"init_alpha=0.5 would be ignored: it applies to sac, as-sac, mbpo and mbpo-as only"):
        RunConfig.from_flat({"algo": NAME, "init_alpha": 0.5})
    with pytest.raises(ConfigError, match=r"unknown config key 'fixed_alpha'"):
        RunConfig.from_flat({"algo": "sac", "fixed_alpha": 0.1})
    with pytest.raises(ConfigError, match=r"fixed_alpha='warm' is not a number"):
        RunConfig.from_flat({"algo": NAME, "fixed_alpha": "warm"})
    with pytest.raises(ValueError, match=r"'sac' is taken by algorithm 'sac'"):
        register(AlgorithmSpec("sac", "sac", "a second SAC", ACTOR_KEYS, plain_label))
    assert variant_label({"algo": NAME}) == "SAC-FIXED-ALPHA" and algo_family(NAME) == "sac"


def test_a_sweep_plans_it_as_train_does(tmp_path):
    (trial,) = plan_sweep(Grid(algos=[NAME], envs={"Pendulum-v1": None}, seeds=[3], sets={"fixed_alpha": 0.05}), tmp_path / "sweep")
    args = _parser().parse_args(["train", "--algo", NAME, "--env", "Pendulum-v1", "--seed", "3", "--set", "fixed_alpha=0.05",
                                 "--no-progress", "--run-dir", str(tmp_path / "t")])
    assert trial.config.to_flat() == _train_config(args)[0].to_flat() and trial.config.algo.option("fixed_alpha") == 0.05


@pytest.mark.slow  # a sweep trial is a process of its own (about 8 s)
def test_it_sweeps_and_the_report_labels_it(tmp_path, monkeypatch):
    # the sweep's trials are processes of their own: they import this module from PYTHONPATH
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    grid = Grid(algos=[NAME], envs={"Pendulum-v1": None}, seeds=[0], steps=300,
                sets={"warmup_steps": 100, "batch_size": 32, "hidden_sizes": [32, 32], "eval_interval": 150,
                          "eval_episodes": 1, "log_interval": 150, "progress": False})
    (trial,) = plan_sweep(grid, tmp_path / "sweep")
    assert trial.config.algo.algo == NAME
    run_sweep([trial], tmp_path / "sweep", jobs=1)
    report = write_report([tmp_path / "sweep"], tmp_path / "report")
    assert report.table.labels == ("SAC-FIXED-ALPHA",) and report.table.families == {"SAC-FIXED-ALPHA": "sac"}


@pytest.mark.slow  # a Ray instance of its own, started in this folder (about 20 s)
def test_it_trains_on_the_ray_runtime(tmp_path, monkeypatch):
    import ray

    from conftest import own_cluster

    if os.environ.get("AFTERSTATE_MUTATION"):
        pytest.skip("Ray-backed test: not run under mutation testing")
    own_cluster()
    monkeypatch.chdir(TESTS)  # Ray's workers import from the driver's working directory, as for a module beside a user's run
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        run = tmp_path / "run"
        assert main(["train", "--algo", NAME, "--env", "Pendulum-v1", "--run-dir", str(run), "--runtime", "ray", "--num-workers", "1",
                     "--set", "fixed_alpha=0.05", "--set", "chunk_size=32", *TINY]) == 0
        assert latest_checkpoint(run, {"algo": NAME}, None).agent["log_alpha"].item() == pytest.approx(math.log(0.05))
    finally:
        ray.shutdown()
