"""Every benchmark script, run at its `--tiny` size: it finishes, and its result file carries the
harness's stamp and plausible numbers (positive rates, the keys BENCHMARKS.md's figures are read
from). No figure is asserted: tiny runs measure nothing worth quoting, only that the script still
works after a refactor. The fast scripts run in this process (`main(argv)`), the ones that start Ray
or compile for tens of seconds run as `python -m ...` and are marked slow."""

from __future__ import annotations

import datetime
import importlib
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import TINY, applicable

from afterstate_rl.sweep import load_grid, plan_sweep, run_trial
from benchmarks import harness

ROOT = Path(__file__).resolve().parents[1]


def tiny_sweep(grid: str, algos: list[str], out: Path, steps: int, sets: dict) -> list[Path]:
    """The trials of configs/sweeps/<grid> for `algos` and seed 0 at `steps` env steps with `sets`
    on top, run in this process as `afterstate sweep` runs each; their run folders."""
    folders = []
    for algo in algos:  # one plan per algorithm: a key of TINY that one algorithm does not read is refused, not dropped
        g = load_grid(ROOT / "configs" / "sweeps" / grid)
        g.algos, g.seeds, g.steps = [algo], [0], steps
        g.sets = {**g.sets, **applicable({**sets, "algo": algo})}
        g.sets.pop("algo")
        for trial in plan_sweep(g, out):
            run_trial(trial.flat, trial.run_dir)
            folders.append(trial.run_dir)
    return folders


def positive(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def run_script(module: str, args: list[str], out: Path, subprocess_run: bool = False) -> dict:
    """Run `module` at --tiny with --json `out`; returns the file it wrote, its stamp checked."""
    argv = [*args, "--tiny", "--json", str(out)]
    if subprocess_run:
        done = subprocess.run([sys.executable, "-m", module, *argv], cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
        assert done.returncode == 0, done.stderr[-3000:]
    else:
        returned = importlib.import_module(module).main(argv)
        assert returned == json.loads(out.read_text())
    result = json.loads(out.read_text())
    assert set(harness.STAMP_KEYS) <= set(result)
    assert result["date"] == datetime.date.today().isoformat()
    if (ROOT / ".git").exists():  # a checkout: the commit it ran on (an exported tree has none to name)
        assert re.fullmatch(r"[0-9a-f]{40}(-dirty)?", result["commit"])
    assert result["cpu"] and result["cores"]["machine"] >= 1
    assert result["torch"] == torch.__version__.split("+")[0] or result["torch"] == torch.__version__
    assert re.fullmatch(r"\d+\.\d+\.\d+.*", result["ray"])
    assert result["command"].startswith(f"python -m {module} ") and "--tiny" in result["command"]
    assert result["tiny"] is True
    return result


# ----- the harness itself ------------------------------------------------------------------------

def test_interleaved_medians_interleave_and_take_the_median():
    calls = []

    def contender(name, rates):
        it = iter(rates)

        def run(n):
            calls.append((name, n))
            return next(it)
        return run

    out = harness.interleaved_medians({"a": contender("a", [3.0, 1.0, 2.0]), "b": contender("b", [10.0, 30.0, 20.0])}, 5, 3)
    assert calls == [("a", 5), ("b", 5)] * 3
    assert out == {"a": {"median": 2.0, "rounds": [3.0, 1.0, 2.0]}, "b": {"median": 20.0, "rounds": [10.0, 30.0, 20.0]}}
    with pytest.raises(ValueError):
        harness.interleaved_medians({}, 0, 1)


def test_rate_of_counts_units_per_second():
    count = []
    run = harness.rate_of(lambda: count.append(1), units=4)
    rate = run(10)
    assert len(count) == 10 and positive(rate)
    assert positive(harness.sgemm_gflops(32, calls=5, rounds=1))


def test_write_result_stamps_and_keeps_the_stamp(tmp_path):
    path = tmp_path / "sub" / "r.json"
    written = harness.write_result(path, {"x": 1, "date": "not this"}, "python -m benchmarks.x --tiny")
    on_disk = json.loads(path.read_text())
    assert on_disk == written and on_disk["x"] == 1
    assert on_disk["date"] == datetime.date.today().isoformat() and on_disk["command"] == "python -m benchmarks.x --tiny"
    assert harness.write_result(None, {"x": 2}, "c")["x"] == 2


# ----- the scripts -------------------------------------------------------------------------------

def test_speed_throughput(tmp_path):
    r = run_script("benchmarks.speed.throughput", [], tmp_path / "r.json")
    assert {"sac", "as-sac"} <= set(r["updates_per_s"])
    assert all(positive(v["median"]) and len(v["rounds"]) == r["rounds"] for v in r["updates_per_s"].values())
    assert positive(r["sgemm_gflops"]) and positive(r["sac_update_gflop"]) and positive(r["sac_compute_limit"])
    c = r["collector"]["Pendulum-v1"]
    assert all(positive(c[k]) for k in ("raw_env_steps_per_s", "collector_env_steps_per_s", "ratio", "random_actions_ratio"))


def test_speed_update_profile(tmp_path):
    r = run_script("benchmarks.speed.update_profile", [], tmp_path / "r.json")
    for algo in ("sac", "as-sac"):
        a = r["algos"][algo]
        assert positive(a["updates_per_s"]) and 0.0 <= a["overhead_share"] <= 1.0
        assert {"sampling", "critic backward", "actor backward"} <= set(a["phases_s"])
        assert all(v >= 0 for v in a["phases_s"].values())
    assert "model update" in r["algos"]["as-sac"]["phases_s"] and "model update" not in r["algos"]["sac"]["phases_s"]


def test_speed_mbpo(tmp_path):
    r = run_script("benchmarks.speed.mbpo", [], tmp_path / "r.json")
    for algo in ("mbpo", "mbpo-as"):
        row = r[algo]
        assert all(positive(row[k]) for k in ("policy_updates_per_s", "ensemble_sample_transitions_per_s", "fit_s_per_epoch"))
        assert row["rollout_transitions_per_s"] >= 0 and row["fit_epochs"] >= 1


@pytest.mark.slow
def test_speed_compile_update(tmp_path):  # torch.compile takes tens of seconds even at tiny sizes
    r = run_script("benchmarks.speed.compile_update", [], tmp_path / "r.json", subprocess_run=True)
    assert positive(r["rates"]["eager"]["median"]) and positive(r["rates"]["compiled"]["median"]) and positive(r["compiled_over_eager"])


def test_paint_env_speed(tmp_path):
    r = run_script("benchmarks.paint.env_speed", ["--device", "cpu"], tmp_path / "r.json")
    (renderer,), (env,), (replay,) = r["renderer"], r["env"], r["replay"]
    assert all(positive(renderer[k]) for k in ("reference_strokes_per_s", "torch_cpu_strokes_per_s", "torch_cpu_vs_reference"))
    assert all(positive(env[k]) for k in ("single_env_steps_per_s", "vector_16_env_steps_per_s", "vector_64_env_steps_per_s"))
    assert replay["bytes_per_transition_at_16_GiB"] >= replay["canvas_bytes"] > 0


def test_paint_update(tmp_path):
    r = run_script("benchmarks.paint.update", [], tmp_path / "r.json")
    (variant,) = r["variants"]
    assert {"whole update (model + policy)", "model update (cVAE step)", "critic forward"} <= set(variant["seconds"])
    assert all(positive(v) for v in variant["seconds"].values())
    assert positive(variant["gflop_per_update"]) and positive(r["sgemm_gflops"]) and positive(variant["floor_s_at_sgemm_rate"])


def test_paint_model(tmp_path):
    r = run_script("benchmarks.paint.model", ["--variants", "stroke", "mlp"], tmp_path / "r.json")
    assert set(r["variants"]) == {"stroke/elbo", "stroke/hybrid", "mlp/elbo", "mlp/hybrid"}
    for row in r["variants"].values():
        assert positive(row["update_s"]) and positive(row["imagine_s"]) and row["held_out_canvas_mse"] >= 0
        assert [p["updates"] for p in row["curve"]] == [1, 2, 3, 4]
    # D.3's cVAE imagines from its posterior mean: its two held-out errors are one.
    assert all(abs(p["canvas_mse"] - p["posterior_mean_mse"]) < 1e-6 for p in r["variants"]["mlp/elbo"]["curve"])


def test_paint_gradients_then_collapse(tmp_path):
    g = run_script("benchmarks.paint.gradients", ["--out", str(tmp_path / "grad")], tmp_path / "g.json")
    assert g["gradients"] and all(math.isfinite(row["reward_grad_norm"]) and row["value_grad_norm"] >= 0 for row in g["gradients"])
    assert g["evals"] and all(positive(l2) for _, l2 in g["evals"])
    c = run_script("benchmarks.paint.collapse", [g["run_dir"]], tmp_path / "c.json")
    (probe,) = c["runs"].values()
    assert probe["env_step"] > 0 and positive(probe["reward_bound"]) and math.isfinite(probe["value"])
    curves = run_script("benchmarks.learning.curves", [g["run_dir"], "--metric", "relative_l2"], tmp_path / "l2.json")
    (row,) = curves["labels"].values()
    assert curves["lower_is_better"] and row["final"]["mean"] == pytest.approx(g["evals"][-1][1]) and row["best"]["mean"] <= row["final"]["mean"]


def test_speed_recsim_env(tmp_path):
    r = run_script("benchmarks.speed.recsim_env", [], tmp_path / "r.json")
    assert all(positive(r["results"]["16"][k]) for k in ("batched_steps_per_s", "sync_vector_steps_per_s", "ratio"))


def test_pendulum_grid_then_curves(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the grid names its preset relative to the repository root
    sets = {**TINY, "warmup_steps": 64, "eval_interval": 100, "checkpoint_interval": 200}
    tiny_sweep("pendulum-cpu.yaml", ["sac", "as-sac-ar"], tmp_path / "runs", 200, sets)
    r = run_script("benchmarks.learning.curves", [str(tmp_path / "runs"), "--threshold", "-2000", "--early", "0-200"], tmp_path / "c.json")
    assert set(r["labels"]) == {"SAC on Pendulum-v1", "AS-SAC-AR on Pendulum-v1"}
    for row in r["labels"].values():
        assert row["seeds"] == [0] and math.isfinite(row["final"]["mean"]) and row["best"]["mean"] >= row["final"]["mean"]
        assert row["steps_to_threshold"]["of"] == 1 and math.isfinite(row["early_area"]["mean"])
        (steps, values), = row["curves"].values()
        assert steps == [100, 200] and len(values) == 2


def test_termination_grid_then_held_out_scores(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    sets = {**TINY, "warmup_steps": 64, "checkpoint_interval": 200, "max_episode_steps": 1000}
    runs = tiny_sweep("termination-cpu.yaml", ["as-sac-learnedterm"], tmp_path / "runs", 200, sets)  # Hopper and Walker2d
    r = run_script("benchmarks.learning.termination", [str(runs[0])], tmp_path / "t.json")
    (row,) = r["runs"]
    for source in ("policy", "random"):
        s = row[source]
        assert s["transitions"] > 0 and s["terminations"] >= 1 and s["tp"] + s["fn"] == s["terminations"]
        assert row[f"{source}_known_function"]["recall"] == 1.0 and row[f"{source}_known_function"]["precision"] == 1.0  # the scoring is exact
    assert r["total"]["random"]["terminations"] == row["random"]["terminations"]


def test_recsim_grid_then_diagnose(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    sets = {k: v for k, v in TINY.items() if k != "eval_max_episode_steps"}
    tiny_sweep("recsim-cpu.yaml", ["dqn", "as-dqn"], tmp_path / "runs", 200, sets)
    r = run_script("benchmarks.learning.recsim_diagnose", [str(tmp_path / "runs")], tmp_path / "d.json")
    assert set(r["agents"]) == {"DQN", "AS-DQN"}
    for (agent,) in r["agents"].values():
        assert 0.0 <= agent["agreement"] <= 1.0 and math.isfinite(agent["q_mean"]) and agent["q_std"] >= 0
    assert all(0.0 < v <= 1.5 for v in r["reward_noise_floor"].values())


def test_sb3_pendulum(tmp_path):
    pytest.importorskip("stable_baselines3")
    r = run_script("benchmarks.learning.sb3_pendulum", [], tmp_path / "r.json")
    assert r["steps"] and all(math.isfinite(v) for v in r["returns"])


@pytest.mark.slow
def test_paint_gpu_on_cpu(tmp_path):  # the paper-scale ResNet-18 nets: ~7 s even at 32×32
    r = run_script("benchmarks.paint.gpu", [], tmp_path / "r.json")
    assert all(positive(r[k]) for k in ("random_env_steps_per_s", "policy_env_steps_per_s", "updates_per_s"))
    assert r["canvas"] == 32 and r["peak_gpu_memory_gib"] is None


@pytest.mark.slow
def test_ray_throughput(tmp_path):  # starts Ray and runs both runtimes: tens of seconds
    r = run_script("benchmarks.ray.throughput", [], tmp_path / "r.json", subprocess_run=True)
    for replay in r["replay"].values():
        assert all(positive(replay[k]) for k in ("local_insert", "local_sample", "ray_insert", "ray_insert_no_log", "ray_sample"))
    assert positive(r["collection"]["raw_env_steps_per_s"]) and positive(r["collection"]["env_workers"]["env_steps_per_s"])
    assert all(positive(r["runtimes"][k]["updates_per_s"]) for k in ("local", "ray"))


def test_ray_sizing_measures_every_component_and_predicts_the_smallest_bound(tmp_path, ray_local):
    from benchmarks.ray.sizing import predict

    r = run_script("benchmarks.ray.sizing", ["--workers", "1", "2", "--measure-shards", "1", "2"], tmp_path / "r.json")
    costs = r["costs"]
    shards = r["replay_shards_measured"]  # rows one and two replay actors served one learner; a batch's copy and merge
    assert all(positive(shards[n][k]) for n in ("1", "2") for k in ("served_rows_per_s", "drawn_rows_per_s"))
    assert positive(costs["replay"]["copy_s_per_batch"]) and positive(costs["replay"]["merge_s_per_batch"])
    assert all(positive(v) for v in costs["env_worker"]["env_steps_per_s"].values()) and costs["env_worker"]["lanes"] == {"1": 4, "2": 2}
    assert all(positive(costs["replay"][k]) for k in ("insert_s_per_transition", "insert_s_per_transition_logged", "sample_s_per_batch",
                                                      "transfer_s_per_batch", "bytes_per_batch"))
    assert positive(costs["learners"]["policy_update_s"]) and positive(costs["learners"]["model_update_s"])
    assert positive(costs["broadcast"]["actor_bytes"]) and positive(costs["driver"]["poll_s_per_actor"])
    for w, p in r["predicted"].items():
        assert p["env_steps_per_s"] == pytest.approx(min(p["bounds"].values())) and p["bounds"][p["bottleneck"]] == p["env_steps_per_s"]
        assert p["updates_per_s"] == pytest.approx(p["env_steps_per_s"] * costs["run"]["updates_per_step"])
    # The same costs again, read back instead of measured, planned for two GPU update times.
    again = run_script("benchmarks.ray.sizing", ["--workers", "1", "2", "--costs", str(tmp_path / "r.json"), "--gpu-update-s", "0.01", "0.1"],
                       tmp_path / "again.json")
    assert again["costs"] == costs and again["costs_from"] == str(tmp_path / "r.json")
    assert [plan["gpu_update_s"] for plan in again["gpu_learner_plans"]] == [0.01, 0.1]
    assert again["gpu_learner_plans"][0]["env_workers"] >= again["gpu_learner_plans"][1]["env_workers"]  # a faster learner needs no fewer
    # The bounds themselves, on costs where each term is known.
    made = {"run": {"updates_per_step": 0.5, "learners_sampling": 2}, "learners": {"policy_update_s": 0.1, "model_update_s": 0.05},
            "replay": {"insert_s_per_transition": 1e-4, "insert_s_per_transition_logged": 2e-4, "sample_s_per_batch": 1e-3},
            "env_worker": {"env_steps_per_s": {"1": 10.0, "4": 8.0}}, "driver": {"poll_s_per_actor": 1e-3, "poll_period_s": 0.5}}
    one = predict(made, 1, cores=64)
    assert one["bottleneck"] == "env workers" and one["env_steps_per_s"] == pytest.approx(10.0)
    many = predict(made, 4, cores=64)
    assert many["bounds"]["env workers"] == pytest.approx(32.0) and many["bounds"]["learners"] == pytest.approx(1 / (0.5 * 0.1))
    assert many["bottleneck"] == "learners" and many["workers_to_feed_learners"] == 3  # 20 env steps/s at 8 per worker
    assert many["bounds"]["replay actor"] == pytest.approx(1 / (2e-4 + 0.5 * 2 * 1e-3))
    cpu = 1 / 8.0 + 2e-4 + 0.5 * 2 * 1e-3 + 0.5 * (0.1 + 0.05)
    assert predict(made, 4, cores=1)["bounds"]["cores"] == pytest.approx(1 / cpu)
    gpu = predict(made, 4, cores=1, gpu_update_s=0.01)  # a GPU learner's update costs the cores nothing
    assert gpu["bounds"]["cores"] == pytest.approx(1 / (1 / 8.0 + 2e-4 + 0.5 * 2 * 1e-3)) and gpu["bounds"]["learners"] == pytest.approx(200)
    moved = {**made, "replay": {**made["replay"], "transfer_s_per_batch": 1e-3}}  # a sampled batch's trip through Ray is the replay's
    assert predict(moved, 4, cores=64)["bounds"]["replay actor"] == pytest.approx(1 / (2e-4 + 0.5 * 2 * 2e-3))
    assert predict(moved, 4, cores=64, shards=2)["bounds"]["replay actor"] == pytest.approx(2 / (2e-4 + 0.5 * 2 * 2e-3))


def test_ray_sizing_plans_the_env_workers_one_gpu_learner_needs():
    from benchmarks.ray.sizing import gpu_learner_plan

    made = {"run": {"updates_per_step": 0.5, "learners_sampling": 2},
            "replay": {"insert_s_per_transition_logged": 2e-4, "sample_s_per_batch": 1e-3},
            "env_worker": {"env_steps_per_s": {"1": 10.0, "4": 8.0}}, "driver": {"poll_s_per_actor": 1e-3, "poll_period_s": 0.5},
            "broadcast": {"actor_bytes": 1000, "publish_every": 50}, "learners": {"policy_update_s": 1.0}}
    replay = 1 / (2e-4 + 0.5 * 2 * 1e-3)  # 833 env steps/s
    slow = gpu_learner_plan(made, 0.1)  # takes 20 env steps/s: 4 workers of 8 supply 32, one of 10 is short
    assert slow["env_steps_per_s"] == pytest.approx(20) and slow["limit"] == "learner" and slow["env_workers"] == 4
    assert slow["measured_workers"] and slow["then"] == "replay actor" and slow["headroom"] == pytest.approx(replay / 20)
    fast = gpu_learner_plan(made, 0.01)  # takes 200: past the measured counts, at 8 per worker
    assert fast["env_workers"] == 25 and not fast["measured_workers"] and fast["limit"] == "learner"
    assert fast["replay_cpu"] == pytest.approx(200 * (2e-4 + 0.5 * 2 * 1e-3)) and fast["cores"] == pytest.approx(25 + fast["replay_cpu"])
    assert fast["broadcast_bytes_per_s"] == pytest.approx(1000 * 25 * 100 / 50)  # every worker fetches each of 2 publications/s
    fastest = gpu_learner_plan(made, 0.001)  # takes 2,000: the replay actor serves 833, which 105 workers supply
    assert fastest["limit"] == "replay actor" and fastest["env_steps_per_s"] == pytest.approx(replay)
    assert fastest["env_workers"] == math.ceil(replay / 8) and fastest["then"] == "learner"
    # Two replay actors serve twice the rows; the learner then merges each batch's parts.
    sharded = gpu_learner_plan({**made, "replay": {**made["replay"], "merge_s_per_batch": 1e-4}}, 0.001, shards=2)
    assert sharded["limits"]["replay actor"] == pytest.approx(2 * replay) and sharded["replay_shards"] == 2
    assert sharded["limits"]["learner"] == pytest.approx(1 / (0.5 * (0.001 + 1e-4)))
    assert gpu_learner_plan(made, 0.001, shards=3)["limit"] == "learner"  # 2,500 rows/s from three, more than the learner's 2,000
    copied = gpu_learner_plan({**made, "replay": {**made["replay"], "copy_s_per_batch": 1e-3}}, 0.001)  # one actor's batch: a copy
    assert copied["limits"]["learner"] == pytest.approx(1 / (0.5 * 0.002))
    crowded = gpu_learner_plan({**made, "driver": {"poll_s_per_actor": 0.02, "poll_period_s": 0.5}}, 0.01)
    assert crowded["limit"] == "driver" and crowded["env_steps_per_s"] == pytest.approx(21 * 8)  # 21 actors polled in a period
    assert crowded["env_workers"] == 21


@pytest.mark.slow
def test_ray_sizing_check_runs_the_ray_runtime(tmp_path):  # both runtimes, then two nodes: about a minute
    r = run_script("benchmarks.ray.sizing", ["--workers", "2", "--check", "--check-shards", "2", "--check-nodes", "2", "1"],
                   tmp_path / "r.json", subprocess_run=True)
    assert positive(r["measured"]["ray_2_workers"]["env_steps_per_s"]) and "error" in r["predicted"]["2"]
    assert positive(r["measured"]["ray_2_workers_2_shards"]["env_steps_per_s"]) and "error" in r["predicted"]["2_workers_2_shards"]
    on_nodes = r["measured_on_nodes"]["ray_2_workers"]
    assert positive(on_nodes["env_steps_per_s"]) and "error" in on_nodes
    assert len(set(on_nodes["placed"]["worker_nodes"])) == 2  # spread: one env worker on each node


@pytest.mark.slow
def test_ray_gpu_on_cpu(tmp_path):
    r = run_script("benchmarks.ray.gpu", ["--gpus", "0"], tmp_path / "r.json", subprocess_run=True)
    case = r["as-sac-halfcheetah"]
    assert positive(case["cpu"]["updates_per_s"]) and positive(case["gpu"]["updates_per_s"])


@pytest.mark.slow
def test_ray_faults(tmp_path):  # a 2-node cluster and a killed replay actor: about a minute
    r = run_script("benchmarks.ray.faults", [], tmp_path / "r.json", subprocess_run=True)
    (case,) = r["cases"]
    assert case["killed"] == "replay" and case["finished"] is True and case["duplicates"] == 0
