"""`afterstate sweep`: a local grid of tiny Pendulum runs, a bad grid refused before anything runs,
skip-and-resume of an interrupted sweep, placement-group bundles, and (slow) trials of the Ray
runtime as Ray tasks in placement groups."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml
from afterstate_rl.run import RunConfig
from afterstate_rl.run.config import compose_preset, read_yaml_config
from afterstate_rl.distributed.actor_table import actor_requests, driver_node_actors
from afterstate_rl.distributed.resources import placement_bundles
from conftest import TINY

from afterstate_rl.cli import main
from afterstate_rl.report import write_report
from afterstate_rl.sweep import (
    DRIVER_CPUS,
    Grid,
    parse_seeds,
    plan_sweep,
    run_state,
    run_sweep,
)

ROOT = Path(__file__).resolve().parents[1]


def tiny_preset(path: Path, **extra) -> Path:
    """configs/pendulum.yaml with TINY on top, as one preset file (its afterstate-only keys are left out for sac)."""
    flat = {**read_yaml_config(ROOT / "configs" / "pendulum.yaml"), **TINY, "total_steps": 200, **extra}
    path.write_text(yaml.safe_dump(flat))
    return path


def journal(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "sweep.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """A finished local sweep: sac and as-sac x seeds 0, 1, 200 env steps each, 2 at a time."""
    root = tmp_path_factory.mktemp("sweep")
    preset, out = tiny_preset(root / "tiny.yaml"), root / "out"
    args = ["sweep", "--config", str(preset), "--algo", "sac", "as-sac", "--env", "Pendulum-v1", "--seeds", "2",
            "--steps", "200", "--out", str(out), "--jobs", "2"]
    return preset, out, args, main(args)


def test_local_sweep_makes_one_run_folder_per_trial(swept, capsys):
    preset, out, _, code = swept
    assert code == 0
    names = sorted(p.name for p in out.iterdir() if (p / "config.yaml").is_file())
    assert names == ["as-sac-Pendulum-v1-s0", "as-sac-Pendulum-v1-s1", "sac-Pendulum-v1-s0", "sac-Pendulum-v1-s1"]
    for name in names:
        run = out / name
        assert run_state(run, 200) == ("done", 200)
        assert pq.read_table(run / "metrics.parquet").to_pylist()[-1]["env_step"] == 200
        config = read_yaml_config(run / "config.yaml")
        assert config["seed"] == int(name[-1]) and config["algo"] == name.rsplit("-Pendulum", 1)[0]
    # The paper's "Ours": the preset's reward_in_actor: false reaches the AS-SAC runs
    assert read_yaml_config(out / "as-sac-Pendulum-v1-s0" / "config.yaml")["reward_in_actor"] is False
    events = journal(out)
    assert sorted(e["trial"] for e in events if e["event"] == "end" and e["exit_code"] == 0) == names
    report = write_report([out], out.parent / "report")  # `afterstate report` reads the folders as they are
    assert set(report.table.labels) == {"SAC", "AS-SAC"}
    assert all(report.table.cells[("Pendulum-v1", label)].n == 2 for label in ("SAC", "AS-SAC"))


def test_a_finished_sweep_run_again_skips_everything(swept, capsys):
    _, out, args, _ = swept
    before = {p: p.stat().st_mtime_ns for p in out.glob("*/checkpoints/*/state.pt")}
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "4 runs: 4 done (skipped), 0 to resume, 0 to start" in printed
    assert "4 done / 0 running / 0 left of 4" in printed
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/checkpoints/*/state.pt")} == before


def test_an_interrupted_sweep_skips_finished_runs_and_resumes_the_unfinished(swept, capsys):
    preset, out, _, _ = swept
    # An unfinished trial: seed 2 trained to step 150 and stopped (as a killed sweep leaves it)
    partial = out / "as-sac-Pendulum-v1-s2"
    assert main(["train", "--config", str(preset), "--algo", "as-sac", "--seed", "2", "--steps", "150", "--run-dir", str(partial),
                 "--no-progress"]) == 0
    assert run_state(partial, 200) == ("resume", 150)
    first_rows = pq.read_table(partial / "metrics.parquet").to_pylist()
    done_before = {p: p.stat().st_mtime_ns for p in out.glob("as-sac-Pendulum-v1-s[01]/checkpoints/*/state.pt")}
    capsys.readouterr()
    assert main(["sweep", "--config", str(preset), "--algo", "as-sac", "--seeds", "0-2", "--steps", "200", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "3 runs: 2 done (skipped), 1 to resume, 0 to start" in printed
    starts = [e for e in journal(out) if e["event"] == "start" and e["trial"] == partial.name]
    assert starts == [{**starts[0], "state": "resume", "step": 150}]
    rows = pq.read_table(partial / "metrics.parquet").to_pylist()
    assert rows[: len(first_rows)] == [r for r in first_rows if r["env_step"] <= 150]  # continued, not started over
    assert rows[-1]["env_step"] == 200 and run_state(partial, 200) == ("done", 200)
    assert {p: p.stat().st_mtime_ns for p in out.glob("as-sac-Pendulum-v1-s[01]/checkpoints/*/state.pt")} == done_before
    # A folder killed before its first checkpoint is started again, its partial files cleared
    killed = out / "as-sac-Pendulum-v1-s3"
    killed.mkdir()
    (killed / "config.yaml").write_text((partial / "config.yaml").read_text().replace("seed: 2", "seed: 3"))
    (killed / "metrics.parquet").write_text("partial")
    trials = plan_sweep(Grid(algos=["as-sac"], seeds=[3], steps=200, config=preset), out)
    assert [t.state for t in trials] == ["restart"]


@pytest.mark.parametrize("args, message", [
    (["--algo", "sac", "as-sacc"], "unknown algorithm or variant 'as-sacc'"),
    (["--algo", "sac", "as-sac", "--set", "batch_sz=3"], "trial sac-Pendulum-v1-s0 (sac on Pendulum-v1, seed 0): unknown config key 'batch_sz'"),
    (["--algo", "as-sac", "sac", "--set", "critic_input=afterstate"], "trial sac-Pendulum-v1-s0 (sac on Pendulum-v1, seed 0): critic_input='afterstate' would be ignored"),
    (["--algo", "as-sac", "--env", "Pendulum-v1", "HalfCheetah-v5", "--vary", "models=[learned, ground-truth]"],
     "trial as-sac-HalfCheetah-v5-models-ground-truth-s0 (as-sac on HalfCheetah-v5, seed 0, models=ground-truth): models='ground-truth' needs exact models"),
    (["--seeds", "3-1"], "the range '3-1' is empty"),
    (["--vary", "batch_size=64"], "expected KEY=[V1, V2, ...]"),
])
def test_a_bad_grid_is_refused_before_any_run_starts(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(tiny_preset(tmp_path / "tiny.yaml")), "--out", str(out), *args]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_grid_file_with_an_unknown_key_or_another_runs_folder_is_refused(tmp_path, capsys, swept):
    grid = tmp_path / "grid.yaml"
    grid.write_text("algos: [sac]\nbatch_size: 64\n")
    assert main(["sweep", str(grid), "--out", str(tmp_path / "out")]) == 2
    assert "unknown grid key(s) 'batch_size'" in capsys.readouterr().err
    # The same folder names with another config: refused, naming the folder and the key
    preset, out, _, _ = swept
    assert main(["sweep", "--config", str(preset), "--algo", "sac", "--seeds", "1", "--set", "batch_size=16", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out / 'sac-Pendulum-v1-s0'} holds a run with another config (batch_size=32 there, 16 in the grid)" in err


def test_every_shipped_sweep_grid_plans(tmp_path):
    grids = sorted((ROOT / "configs" / "sweeps").glob("*.yaml"))
    assert grids
    for grid in grids:
        assert main(["sweep", str(grid), "--out", str(tmp_path / grid.stem), "--dry-run"]) == 0


def test_presets_name_the_papers_method_and_its_variants():
    for name in ("pendulum", "pendulum-paper", "mujoco", "mujoco-cpu", "mujoco-paper"):
        text = (ROOT / "configs" / f"{name}.yaml").read_text()
        config = RunConfig.from_flat(read_yaml_config(ROOT / "configs" / f"{name}.yaml"))
        assert config.algo.algo == "as-sac" and config.algo.reward_in_actor is False and config.algo.critic_input == "state-afterstate"
        assert "Table 4 values kept" in text and "Cut" in text
    cpu = RunConfig.from_flat(read_yaml_config(ROOT / "configs" / "mujoco-cpu.yaml"))
    assert (cpu.runtime.total_steps, cpu.runtime.updates_per_step, cpu.algo.batch_size, cpu.task.num_envs) == (500_000, 0.0625, 256, 16)
    paper = RunConfig.from_flat(read_yaml_config(ROOT / "configs" / "mujoco-paper.yaml"))
    assert (paper.runtime.total_steps, paper.runtime.updates_per_step) == (10_000_000, 0.0625)
    assert RunConfig.from_flat(read_yaml_config(ROOT / "configs" / "pendulum-paper.yaml")).runtime.total_steps == 1_000_000
    # Another algorithm over the preset: its afterstate-only keys are left out, keys given on top are kept
    flat, dropped = compose_preset(read_yaml_config(ROOT / "configs" / "pendulum.yaml"), {"algo": "sac"})
    assert dropped == [] and RunConfig.from_flat(flat).algo.algo == "sac"  # reward_in_actor: false is the default
    flat, dropped = compose_preset(read_yaml_config(ROOT / "configs" / "paint-synthetic.yaml"), {"algo": "ddpg"})
    assert dropped == ["reward_in_actor"] and RunConfig.from_flat(flat).algo.algo == "ddpg"
    assert compose_preset({"algo": "as-sac", "reward_in_actor": False}, {"algo": "sac", "reward_in_actor": False})[1] == []


def test_seeds_and_placement_bundles():
    assert parse_seeds(3) == parse_seeds("3") == [0, 1, 2] and parse_seeds("0-2,7") == [0, 1, 2, 7] and parse_seeds([4, 1]) == [1, 4]
    config = RunConfig.from_flat({"runtime": "ray", "num_workers": 2, "policy_learner_gpus": 0.5})
    bundles, index = placement_bundles(actor_requests(config), {"CPU": DRIVER_CPUS}, driver_node_actors(config))
    assert bundles[0] == {"CPU": 0.5}  # the driver and the replay, which must share its node
    assert sorted(map(str, bundles[1:])) == sorted(map(str, [{"CPU": 0.25}, {"CPU": 0.25}, {"CPU": 0.5}, {"CPU": 0.5, "GPU": 0.5}]))
    assert index["replay"] == 0 and bundles[index["policy learner"]] == {"CPU": 0.5, "GPU": 0.5}
    assert sum(b.get("CPU", 0) for b in bundles) == pytest.approx(DRIVER_CPUS + sum(r["CPU"] for r in actor_requests(config).values()))


@pytest.mark.slow
def test_ray_runtime_trials_each_get_their_placement_group(tmp_path, ray_local):
    """Two Ray-runtime trials needing 1.75 of the 2 CPUs each (their whole placement group): both finish, one after the other."""
    import ray

    preset = tiny_preset(tmp_path / "tiny.yaml", runtime="ray", num_workers=1, chunk_size=16, resource_wait_s=5)
    trials = plan_sweep(Grid(algos=["as-sac"], seeds=[0, 1], steps=200, config=preset), tmp_path / "out")
    assert [sum(b["CPU"] for b in t.bundles()) for t in trials] == [pytest.approx(1.75)] * 2  # 1.5 of actors + the driver: two do not fit 2 CPUs
    result = run_sweep(trials, tmp_path / "out", address=ray.get_runtime_context().gcs_address)
    assert result.done == sorted(t.name for t in trials) and not result.failed
    for t in trials:
        assert run_state(t.run_dir, 200)[0] == "done"
    events = journal(tmp_path / "out")
    spans = sorted((min(e["time"] for e in events if e["trial"] == t.name), max(e["time"] for e in events if e["trial"] == t.name))
                   for t in trials)
    assert spans[0][1] <= spans[1][0] + 1.5  # the second waited for the first's placement group (journal polling: ~1 s)


def test_a_grid_gives_each_env_its_own_keys_over_the_preset(tmp_path):
    from afterstate_rl.learners.mbpo import ROLLOUT_SCHEDULES

    from afterstate_rl.sweep import load_grid

    grid = load_grid(ROOT / "configs" / "sweeps" / "mbpo-paper.yaml")
    grid.config = ROOT / grid.config
    grid.algos = [*grid.algos, "sac"]  # a trial that reads none of MBPO's keys: the per-env ones are dropped, not refused
    trials = {t.name: t for t in plan_sweep(grid, tmp_path / "out")}
    budgets = {"Hopper-v5": 125_000, "Walker2d-v5": 300_000, "HalfCheetah-v5": 400_000, "Ant-v5": 300_000}
    for env, steps in budgets.items():
        mbpo = trials[f"mbpo-{env}-s0"].config
        assert mbpo.task.env == env and mbpo.runtime.total_steps == steps
        assert tuple(mbpo.algo.rollout_schedule) == ROLLOUT_SCHEDULES[env]  # the original's schedule, as the code's table
        assert mbpo.runtime.updates_per_step == 20 and mbpo.algo.rollout_batch_size == 100_000  # the preset's, kept
        sac = trials[f"sac-{env}-s0"].config
        assert sac.runtime.total_steps == steps and sac.algo.rollout_schedule is None
