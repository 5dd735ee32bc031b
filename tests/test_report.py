"""`afterstate report` on run folders written here in the runtimes' format: the table's numbers
(worked out by hand from the returns written), the figures, the labels, and every bad input."""

import csv
import io
import json
import shutil

import gymnasium as gym
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from afterstate_rl.cli import main
from afterstate_rl.run import LocalRuntime, RunConfig
from afterstate_rl.report import (FIG4_ACTIONS, ReportError, collect_runs, learning_curve, q_landscape, slug, variant_label,
                                              write_report)
from afterstate_rl.run.folder import EVAL_SEED_OFFSET, write_run_config
from afterstate_rl.run.checkpoint import latest_checkpoint
from afterstate_rl.learners import AlgoConfig, build
from conftest import applicable

STEPS = (1000, 2000, 3000)
# (task, algo, extra config) -> per seed the eval returns at STEPS; the last one is the final return.
RETURNS = {
    ("Pendulum-v1", "sac", ()): {0: (-900.0, -400.0, -200.0), 1: (-800.0, -300.0, -180.0)},
    ("Pendulum-v1", "as-sac", (("reward_in_actor", False),)): {0: (-700.0, -200.0, -150.5), 1: (-600.0, -250.0, -149.5)},
    ("Pendulum-v1", "as-sac", (("reward_in_actor", False), ("models", "ground-truth"))): {0: (-500.0, -170.0, -160.0), 1: (-400.0, -180.0, -170.0)},
    ("Pendulum-v1", "td3", ()): {0: (-1000.0, -500.0, -300.0), 1: (-1100.0, -600.0, -310.0)},
    ("HalfCheetah-v5", "sac", ()): {0: (100.0, 900.0, 2000.0), 1: (200.0, 1000.0, 2400.0)},
    ("HalfCheetah-v5", "as-sac", (("reward_in_actor", False),)): {0: (150.0, 800.0, 1500.0), 1: (250.0, 700.0, 1700.0)},
}
PNG = b"\x89PNG\r\n\x1a\n"


def write_run(run_dir, env, algo, seed, returns, steps=STEPS, **extra):
    """A run folder as a runtime leaves it: config.yaml, eval/step_<N>.json, metrics.parquet."""
    config = RunConfig.from_flat({"env": env, "algo": algo, "seed": seed, "total_steps": steps[-1] if steps else 3000,
                                  "eval_interval": 1000, "log_interval": 1000, **extra})
    run_dir.mkdir(parents=True)
    write_run_config(run_dir, config)
    (run_dir / "eval").mkdir()
    for step, value in zip(steps, returns):
        record = {"env_step": step, "mean": value, "std": 1.0, "returns": [value - 1.0, value + 1.0]}
        (run_dir / "eval" / f"step_{step:012d}.json").write_text(json.dumps(record))
    rows = [{"env_step": s, "updates": s, "eval_return": v, "critic_loss": 1.0} for s, v in zip(steps, returns)]
    if rows:
        pq.write_table(pa.Table.from_pylist(rows), run_dir / "metrics.parquet")
    return run_dir


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "runs"
    for (env, algo, extra), seeds in RETURNS.items():
        for seed, returns in seeds.items():
            name = f"{algo}{''.join(f'-{v}' for _, v in extra)}-{env}-s{seed}"
            write_run(root / name, env, algo, seed, returns, **dict(extra))
    return root


def read_csv(path) -> dict[str, dict[str, str]]:
    return {row["task"]: row for row in csv.DictReader(io.StringIO(path.read_text()))}


def test_table_curves_and_figures_from_run_folders(runs, tmp_path):
    out = tmp_path / "report"
    report = write_report([runs], out)
    # synthetic runs have no checkpoints: Fig. 4 is the one thing not made, and said so per folder
    assert report.notes[-1] == "Fig. 4 not drawn: no checkpoint of its runs could be read"
    assert sorted(report.notes[:-1]) == sorted(f"Fig. 4: {runs / name} left out: {runs / name} holds no checkpoint (looked for "
                                               f"{runs / name / 'checkpoints' / 'step_<N>'})"
                                               for name in ("sac-Pendulum-v1-s0", "sac-Pendulum-v1-s1", "as-sac-False-Pendulum-v1-s0",
                                                            "as-sac-False-Pendulum-v1-s1"))
    assert report.table.labels == ("SAC", "AS-SAC", "AS-SAC-GT", "TD3")  # by family, plain first
    assert report.table.tasks == ("Pendulum-v1", "HalfCheetah-v5")
    # By hand: SAC on Pendulum ends at -200 and -180: mean -190, population std 10. AS-SAC: -150.5
    # and -149.5 -> -150 ± 0.5, the best of the sac family; GT: -160, -170 -> -165 ± 5; TD3 alone in
    # its family, so not bold. HalfCheetah (>= 1000: no decimals): SAC 2000, 2400 -> 2200 ± 200,
    # bold; AS-SAC 1500, 1700 -> 1600 ± 100.
    table = (out / "table.md").read_text().splitlines()
    assert table[2] == "| Task | SAC | AS-SAC | AS-SAC-GT | TD3 |"
    assert table[4] == "| Pendulum-v1 | -190.0 ± 10.0 | **-150.0 ± 0.5** | -165.0 ± 5.0 | -305.0 ± 5.0 |"
    assert table[5] == "| HalfCheetah-v5 | **2200 ± 200** | 1600 ± 100 | – | – |"
    assert "over 2 seeds" in table[0]
    rows = read_csv(out / "table.csv")
    pendulum, cheetah = rows["Pendulum-v1"], rows["HalfCheetah-v5"]
    assert float(pendulum["SAC mean"]) == np.mean([-200.0, -180.0]) == -190.0
    assert float(pendulum["SAC std"]) == np.std([-200.0, -180.0]) == 10.0
    assert float(pendulum["AS-SAC std"]) == pytest.approx(0.5)
    assert (pendulum["AS-SAC best"], pendulum["SAC best"], pendulum["TD3 best"]) == ("1", "0", "0")
    assert pendulum["SAC n"] == "2" and cheetah["AS-SAC-GT mean"] == "" and cheetah["SAC best"] == "1"

    # Curves: at every evaluation step the mean and std over the two seeds.
    sac = [r for r in collect_runs([runs], []) if r.task == "Pendulum-v1" and r.label == "SAC"]
    curve = learning_curve(sac)
    assert curve.steps.tolist() == list(STEPS)
    assert curve.mean.tolist() == [-850.0, -350.0, -190.0] and curve.std.tolist() == [50.0, 50.0, 10.0]
    for name in ("curves/Pendulum-v1.png", "curves/HalfCheetah-v5.png", "fig6_learned_vs_gt.png"):
        assert_png(out / name)
    assert not (out / "fig4_q_landscape.png").exists()
    page = (out / "report.md").read_text()
    assert "![Pendulum-v1](curves/Pendulum-v1.png)" in page and "![Fig. 6](fig6_learned_vs_gt.png)" in page
    assert table[4] in page and "Fig. 4 not drawn" in page


def assert_png(path):
    """A real picture: the PNG signature, and pixels that are not all one colour."""
    from matplotlib.image import imread

    assert path.read_bytes()[:8] == PNG, path
    pixels = imread(path)
    assert pixels.ndim == 3 and pixels.shape[0] > 100 and pixels.std() > 0.01, path


def test_curves_interpolate_seeds_and_stop_at_the_shortest(tmp_path):
    a = write_run(tmp_path / "a", "Pendulum-v1", "sac", 0, (-400.0, -200.0, -100.0), steps=(1000, 2000, 3000))
    b = write_run(tmp_path / "b", "Pendulum-v1", "sac", 1, (-300.0, -100.0), steps=(1500, 2500))
    curve = learning_curve(collect_runs([a, b], []))
    assert curve.steps.tolist() == [1000, 1500, 2000, 2500]
    # seed 1 before its first evaluation holds its first value (np.interp), seed 0 at 1500 and 2500 is interpolated
    seed0, seed1 = np.array([-400.0, -300.0, -200.0, -150.0]), np.array([-300.0, -300.0, -200.0, -100.0])
    assert np.allclose(curve.mean, (seed0 + seed1) / 2) and np.allclose(curve.std, np.abs(seed0 - seed1) / 2)


def test_labels_name_what_differs_from_the_papers_method():
    base = {"algo": "as-sac", "critic_input": "state-afterstate", "reward_in_actor": False, "models": "learned"}
    assert variant_label(base) == "AS-SAC"
    assert variant_label({**base, "reward_in_actor": True}) == "AS-SAC-AR"
    assert variant_label({**base, "models": "ground-truth"}) == "AS-SAC-GT"
    assert variant_label({**base, "critic_input": "afterstate"}) == "AS-SAC-SingleInput"
    assert variant_label({**base, "critic_input": "state-latent", "reward_in_actor": True}) == "AS-SAC-Latent-AR"
    assert variant_label({**base, "imagined_termination": "value"}) == "AS-SAC-ValueTerm"
    assert variant_label({"algo": "sac", "reward_in_actor": True}) == "SAC"  # plain algorithms have no variants
    assert variant_label({"algo": "as-td3", "reward_in_actor": False}) == "AS-TD3"
    assert variant_label({**base, "critic_input": "latent"}) == "AS-SAC-LatentOnly"
    # the DQN family follows appendix C.2's names: AS-DQN is V(f_trans(s, a)); it has no actor, so no AR
    assert variant_label({"algo": "as-dqn", "critic_input": "afterstate", "reward_in_actor": True}) == "AS-DQN"
    assert variant_label({"algo": "as-dqn", "critic_input": "latent"}) == "AS-DQN-Latent"
    assert variant_label({"algo": "as-dqn", "critic_input": "state-afterstate"}) == "AS-DQN-StateInput"
    assert variant_label({"algo": "dqn"}) == "DQN"
    assert variant_label({"algo": "dqn", "double_q": True}) == "DQN-Double"
    assert variant_label({"algo": "as-dqn", "critic_input": "latent", "double_q": True}) == "AS-DQN-Latent-Double"
    # a key an older config.yaml lacks takes the code's default
    assert variant_label({"algo": "as-sac"}) == ("AS-SAC-AR" if AlgoConfig().reward_in_actor else "AS-SAC")


def test_bad_input_is_skipped_with_a_note_naming_the_folder(runs, tmp_path):
    empty = write_run(runs / "empty", "Pendulum-v1", "sac", 5, (), steps=())
    mixed = write_run(runs / "mixed", "Pendulum-v1", "sac", 7, (-1.0, -1.0, -1.0), eval_max_episode_steps=100)
    twin = runs / "twin"
    shutil.copytree(runs / "sac-Pendulum-v1-s0", twin)
    broken = runs / "broken"
    broken.mkdir()
    (broken / "config.yaml").write_text("algo: [sac\n")
    (runs / "sac-Pendulum-v1-s1" / "eval" / "step_000000000500.json").write_text("{not json")
    report = write_report([runs, tmp_path / "nowhere"], tmp_path / "report", columns=["AS-SAC", "SAC", "DDPG"])
    notes = "\n".join(report.notes)
    assert f"{empty} skipped: no evaluations" in notes
    assert f"{mixed} skipped: mixed tasks in one row" in notes and "eval_max_episode_steps=100 (the others None)" in notes
    assert f"{twin} skipped: {runs / 'sac-Pendulum-v1-s0'} is already the SAC run of Pendulum-v1 with seed 0" in notes
    assert f"{broken} skipped: {broken / 'config.yaml'} is not valid YAML" in notes
    assert f"{runs / 'sac-Pendulum-v1-s1' / 'eval' / 'step_000000000500.json'} is not an evaluation record" in notes
    assert f"{tmp_path / 'nowhere'}: no such folder, skipped" in notes
    assert "column DDPG: no run has this label" in notes
    # what is left is the table of the good runs, in the columns asked for
    assert report.table.labels == ("AS-SAC", "SAC")
    assert report.table.cells[("Pendulum-v1", "SAC")].finals == (-200.0, -180.0)
    assert (tmp_path / "report" / "table.md").read_text().splitlines()[4] == "| Pendulum-v1 | **-150.0 ± 0.5** | -190.0 ± 10.0 |"


def test_nothing_to_report_fails_naming_the_folders(tmp_path, capsys):
    empty = write_run(tmp_path / "runs" / "empty", "Pendulum-v1", "sac", 0, (), steps=())
    with pytest.raises(ReportError, match="no run folder with evaluations"):
        write_report([tmp_path / "runs"], tmp_path / "report")
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "report")]) == 2
    assert f"{empty} skipped: no evaluations" in capsys.readouterr().err
    assert not (tmp_path / "report").exists()


def test_paint_figures_are_gathered(runs, tmp_path):
    from matplotlib.figure import Figure

    run = runs / "sac-HalfCheetah-v5-s0"
    for step, colour in ((1000, "red"), (3000, "blue")):  # any task whose kind draws figures
        figure = Figure(figsize=(2, 2))
        figure.patch.set_facecolor(colour)
        figure.savefig(run / "eval" / f"step_{step:012d}.png")
    report = write_report([runs], tmp_path / "report")
    gathered = tmp_path / "report" / "fig3" / "HalfCheetah-v5_SAC_s0_step_3000.png"
    assert gathered in report.written and gathered.read_bytes() == (run / "eval" / "step_000000003000.png").read_bytes()
    assert len(list((tmp_path / "report" / "fig3").iterdir())) == 1
    assert "fig3/HalfCheetah-v5_SAC_s0_step_3000.png" in (tmp_path / "report" / "report.md").read_text()


@pytest.fixture(scope="module")
def tiny_pendulum_runs(tmp_path_factory):
    """Two real 300-step Pendulum runs with their final checkpoints: SAC and AS-SAC (the paper's, no AR)."""
    from conftest import TINY

    root = tmp_path_factory.mktemp("fig4")
    for algo, extra in (("sac", {}), ("as-sac", {"reward_in_actor": False})):
        config = RunConfig.from_flat(applicable({**TINY, "algo": algo, "total_steps": 300, "checkpoint_interval": 300, **extra}))
        LocalRuntime(config, root / algo).run()
    return root


def test_fig4_q_landscape_from_final_checkpoints(tiny_pendulum_runs, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", str(tiny_pendulum_runs), "--out", str(out)]) == 0
    assert_png(out / "fig4_q_landscape.png")
    assert "fig4_q_landscape.png" in capsys.readouterr().out
    torques = np.linspace(-2.0, 2.0, FIG4_ACTIONS)
    s0, q = q_landscape(tiny_pendulum_runs / "sac", torques)
    # the initial state of the run's first evaluation episode (run seed 0)
    expected_s0 = gym.make("Pendulum-v1").reset(seed=EVAL_SEED_OFFSET)[0]
    assert np.allclose(s0, expected_s0)
    # SAC: the min of the twin critic heads at normalised actions torque / 2, from the checkpoint
    agent = build(AlgoConfig(algo="sac", hidden_sizes=(32, 32)), (3,), 1, "Pendulum-v1")
    agent.load_state_dict(latest_checkpoint(tiny_pendulum_runs / "sac", {}, load_replay=None).agent)
    with torch.no_grad():
        direct = agent.policy_learner.critic(torch.as_tensor(s0).expand(FIG4_ACTIONS, 3), torch.as_tensor(torques / 2, dtype=torch.float32)[:, None])
    assert q.shape == (FIG4_ACTIONS,) and np.allclose(q, direct.min(0).values.numpy(), atol=1e-5)
    s0_as, q_as = q_landscape(tiny_pendulum_runs / "as-sac", torques)
    assert np.allclose(s0_as, s0) and np.isfinite(q_as).all() and q_as.std() > 0


def test_fig4_refuses_a_checkpoint_of_another_algorithm(tiny_pendulum_runs, tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(tiny_pendulum_runs, runs)
    shutil.rmtree(runs / "as-sac" / "checkpoints")
    shutil.copytree(runs / "sac" / "checkpoints", runs / "as-sac" / "checkpoints")  # SAC's weights in the AS-SAC folder
    report = write_report([runs], tmp_path / "report")
    (note,) = [n for n in report.notes if n.startswith("Fig. 4:")]
    assert str(runs / "as-sac") in note and "was written for algo='sac', this run has algo='as-sac'" in note
    assert (tmp_path / "report" / "fig4_q_landscape.png").exists()  # SAC's panel is still drawn


def test_fig7_draws_the_dqn_family_on_recsim_from_metrics(tmp_path):
    """Fig. 7's reward-loss panel averages metrics.parquet's reward_loss over seeds; DQN, which
    has no reward model, is left out of that panel only."""
    from afterstate_rl.report import metric_curve

    root = tmp_path / "recsim"
    losses = {0: (0.95, 0.90, 0.88), 1: (0.93, 0.89, 0.86)}
    for algo, extra in (("dqn", {}), ("as-dqn", {"critic_input": "afterstate"})):
        for seed in (0, 1):
            run = write_run(root / f"{algo}-s{seed}", "afterstate_rl/RecSim-v0", algo, seed, (10.0 + seed, 12.0, 13.0 + seed), **extra)
            rows = [{"env_step": s, "updates": s, "eval_return": None, "q_std": 0.1 * (i + 1),
                     "reward_loss": losses[seed][i] if algo == "as-dqn" else None} for i, s in enumerate(STEPS)]
            pq.write_table(pa.Table.from_pylist(rows), run / "metrics.parquet")
    report = write_report([root], tmp_path / "out")
    assert (tmp_path / "out" / "fig7.png").read_bytes().startswith(PNG)
    assert "| afterstate_rl/RecSim-v0 | 13.5 ± 0.5 | 13.5 ± 0.5 |" in (tmp_path / "out" / "table.md").read_text().replace("**", "")
    runs = [r for r in collect_runs([root], []) if r.label == "AS-DQN"]
    curve = metric_curve(runs, "reward_loss")
    assert np.allclose(curve.mean, [0.94, 0.895, 0.87]) and np.allclose(curve.std, [0.01, 0.005, 0.01])
    assert metric_curve([r for r in collect_runs([root], []) if r.label == "DQN"], "reward_loss") is None
    assert any(p.name == "fig7.png" for p in report.written)


def test_the_table_holds_the_final_evaluation_not_the_best(tmp_path):
    for seed, returns in ((0, (-300.0, -100.0, -250.0)), (1, (-200.0, -120.0, -350.0))):
        write_run(tmp_path / "runs" / f"s{seed}", "Pendulum-v1", "sac", seed, returns)
    report = write_report([tmp_path / "runs"], tmp_path / "out")
    cell = report.table.cells[("Pendulum-v1", "SAC")]
    assert cell.finals == (-250.0, -350.0) and cell.mean == -300.0 and cell.std == 50.0


def test_runs_of_different_budgets_are_never_averaged_in_a_cell_or_a_curve(tmp_path):
    root = tmp_path / "runs"
    write_run(root / "long-s0", "Pendulum-v1", "sac", 0, (-400.0, -200.0, -140.0), steps=(4000, 8000, 12000))
    write_run(root / "long-s1", "Pendulum-v1", "sac", 1, (-420.0, -220.0, -150.0), steps=(4000, 8000, 12000))
    write_run(root / "short-s0", "Pendulum-v1", "sac", 0, (-600.0, -256.0), steps=(1504, 3008))
    write_run(root / "short-s0-td3", "Pendulum-v1", "td3", 0, (-700.0, -300.0), steps=(1504, 3008))
    unfinished = write_run(root / "unfinished-s2", "Pendulum-v1", "sac", 2, (-600.0, -500.0, -230.0), steps=(2000, 4000, 8000))
    (unfinished / "config.yaml").write_text((unfinished / "config.yaml").read_text().replace("total_steps: 8000", "total_steps: 12000"))
    report = write_report([root], tmp_path / "out")
    table = report.table
    assert table.tasks == ("Pendulum-v1 @ 3,008 steps", "Pendulum-v1 @ 8,000 steps", "Pendulum-v1 @ 12,000 steps")
    cells = {row: table.cells[(row, "SAC")].finals for row in table.tasks}
    assert cells == {"Pendulum-v1 @ 12,000 steps": (-140.0, -150.0), "Pendulum-v1 @ 8,000 steps": (-230.0,),
                     "Pendulum-v1 @ 3,008 steps": (-256.0,)}
    assert table.cells[("Pendulum-v1 @ 3,008 steps", "TD3")].finals == (-300.0,) and ("Pendulum-v1 @ 12,000 steps", "TD3") not in table.cells
    assert any("runs at 3,008, 8,000, 12,000 env steps" in n for n in report.notes)
    assert (f"{unfinished} is unfinished: last evaluation at env step 8000 of total_steps=12000; that one is used"
            in report.notes)
    assert report.table.families == {"SAC": "sac", "TD3": "td3"}
    # one figure per row, from the same runs as its cells
    for row in table.tasks:
        assert_png(tmp_path / "out" / "curves" / f"{slug(row)}.png")
    long_runs = [r for r in collect_runs([root], []) if r.row == "Pendulum-v1 @ 12,000 steps"]
    assert learning_curve(long_runs).steps.tolist() == [4000, 8000, 12000]


def test_evaluation_records_are_read_by_their_own_step_and_other_files_are_passed_over(tmp_path):
    run = write_run(tmp_path / "r", "Pendulum-v1", "sac", 0, (-300.0, -200.0, -100.0))
    (run / "eval" / "step_000000001000.png").write_bytes(PNG)  # sorts between two records
    (run / "eval" / "step_000000002000.json").write_text(json.dumps({"mean": -200.0}))  # no env_step: the file's
    (run / "eval" / "step_000000003000.json").write_text(json.dumps({"env_step": 3008, "mean": -100.0}))
    notes = []
    (loaded,) = collect_runs([run], notes)
    assert loaded.steps.tolist() == [1000, 2000, 3008] and loaded.returns.tolist() == [-300.0, -200.0, -100.0]
    assert loaded.flat["algo"] == "sac" and loaded.seed == 0 and loaded.budget == 3000 and loaded.row == "Pendulum-v1"
    (run / "eval" / "step_000000002000.json").write_text("[1, 2]")
    collect_runs([run], notes)
    assert any("step_000000002000.json is not an evaluation record (TypeError:" in n for n in notes)
    curve = learning_curve([loaded, loaded])
    assert curve.n == 2


def test_a_run_without_an_eval_folder_or_an_env_is_skipped_with_a_note(tmp_path):
    bare = write_run(tmp_path / "bare", "Pendulum-v1", "sac", 0, (-1.0,), steps=(2000,))
    shutil.rmtree(bare / "eval")
    no_env = write_run(tmp_path / "no-env", "Pendulum-v1", "sac", 1, (-1.0,), steps=(2000,))
    (no_env / "config.yaml").write_text("algo: sac\n")
    notes = []
    assert collect_runs([bare, no_env], notes) == []
    assert notes == [f"{bare} skipped: no evaluations (no eval/step_<N>.json)", f"{no_env} skipped: its config.yaml has no env"]


def test_a_task_outside_the_registry_gets_a_row_after_the_known_ones(tmp_path, monkeypatch):
    write_run(tmp_path / "a", "Pendulum-v1", "sac", 0, (-1.0,), steps=(2000,))
    other = write_run(tmp_path / "b", "Pendulum-v1", "sac", 0, (-2.0,), steps=(2000,))
    (other / "config.yaml").write_text((other / "config.yaml").read_text().replace("env: Pendulum-v1", "env: MyEnv-v0"))
    table = write_report([tmp_path / "a", other], tmp_path / "out").table
    assert table.tasks == ("Pendulum-v1", "MyEnv-v0") and table.cells[("MyEnv-v0", "SAC")].finals == (-2.0,)


def test_two_budgets_are_two_rows_and_the_notes_say_what_was_left_out(tmp_path):
    write_run(tmp_path / "a", "Pendulum-v1", "sac", 0, (-1.0,), steps=(2000,))
    write_run(tmp_path / "b", "Pendulum-v1", "sac", 1, (-2.0,), steps=(3000,))
    mixed = write_run(tmp_path / "c", "Pendulum-v1", "sac", 2, (-3.0,), steps=(2000,), eval_max_episode_steps=100, max_episode_steps=150)
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "config.yaml").write_text("runtime:\n  total_steps: 2000\n")
    unseeded = tmp_path / "unseeded"
    shutil.copytree(tmp_path / "a", unseeded)
    (unseeded / "config.yaml").write_text("algo: sac\nenv: Pendulum-v1\ntotal_steps: 2000\n")
    notes = []
    runs = collect_runs([tmp_path / "a", tmp_path / "b", mixed, bare, unseeded], notes)
    assert sorted(r.row for r in runs) == ["Pendulum-v1 @ 2,000 steps", "Pendulum-v1 @ 3,000 steps"]
    assert "Pendulum-v1: runs at 2,000, 3,000 env steps; one table row and one figure per budget, none averaged across budgets" in notes
    assert (f"{mixed} skipped: mixed tasks in one row, its Pendulum-v1 task differs from that of the other 3 Pendulum-v1 run(s): "
            "max_episode_steps=150 (the others None), eval_max_episode_steps=100 (the others None)") in notes
    assert f"{bare} skipped: its config.yaml has no algo or env" in notes
    assert f"{unseeded} skipped: {tmp_path / 'a'} is already the SAC run of Pendulum-v1 @ 2,000 steps with seed 0" in notes


def test_fig7_draws_the_ceilings_the_evaluations_record_and_one_point_runs_get_markers(tmp_path):
    from afterstate_rl.report import Curve, _marker, fig7_references

    root = tmp_path / "recsim"
    for seed, (greedy, random) in enumerate(((14.0, 9.5), (14.4, 10.1))):
        run = write_run(root / f"dqn-s{seed}", "afterstate_rl/RecSim-v0", "dqn", seed, (10.0, 12.0, 13.0))
        last = sorted((run / "eval").glob("step_*.json"))[-1]
        last.write_text(json.dumps({**json.loads(last.read_text()), "greedy_return": greedy, "random_return": random}))
    groups = {"DQN": collect_runs([root], [])}
    assert fig7_references(groups) == pytest.approx({"greedy": 14.2, "random": 9.8})
    assert fig7_references({"DQN": []}) == {}
    one = Curve(np.array([1000]), np.array([1.0]), np.array([0.0]), 1)
    assert _marker(one) == "o" and _marker(Curve(np.arange(5), np.zeros(5), np.zeros(5), 1)) is None


def test_a_figure_that_cannot_be_drawn_says_why_in_its_place(runs, tmp_path):
    write_report([runs / "sac-HalfCheetah-v5-s0", runs / "sac-HalfCheetah-v5-s1"], tmp_path / "out")
    page = (tmp_path / "out" / "report.md").read_text()
    for fig in ("Fig. 4", "Fig. 6"):
        section = page.split(f"## {fig}")[1].split("## ")[0]
        assert f"{fig} not drawn: it needs Pendulum-v1 runs" in section


def test_the_paint_grid_names_its_rows(tmp_path):
    import cv2

    from afterstate_rl.envs.paint.env import GRID_LABEL_WIDTH, save_grid

    targets, canvases = np.full((3, 32, 32, 3), 200, np.uint8), np.zeros((3, 32, 32, 3), np.uint8)
    save_grid(str(tmp_path / "grid.png"), targets, canvases)
    image = cv2.imread(str(tmp_path / "grid.png"))
    assert image.shape == (64, GRID_LABEL_WIDTH + 10 * 32, 3)
    margin = image[:, :GRID_LABEL_WIDTH]
    assert (margin < 128).any(axis=2)[:32].any() and (margin < 128).any(axis=2)[32:].any()  # text in each row's margin


def test_an_archive_of_run_folders_reports_as_the_folders_do(runs, tmp_path, capsys):
    """`afterstate report RUNS --archive F.tar.gz` packs what a report reads (one file for a
    finished study); the report of the archive is the report of the folders."""
    import tarfile

    (runs / "sac-Pendulum-v1-s0" / "checkpoints").mkdir()
    (runs / "sac-Pendulum-v1-s0" / "checkpoints" / "state.pt").write_bytes(b"not packed")
    archive = tmp_path / "study.tar.gz"
    assert main(["report", str(runs), "--archive", str(archive)]) == 0
    first = archive.read_bytes()
    assert main(["report", str(runs), "--archive", str(archive)]) == 0
    assert archive.read_bytes() == first  # the same runs, the same bytes: a re-pack is no change to commit
    with tarfile.open(archive) as tar:
        names = tar.getnames()
    assert "sac-Pendulum-v1-s0/config.yaml" in names and any(n.startswith("sac-Pendulum-v1-s0/eval/step_") for n in names)
    assert not any("checkpoints" in n for n in names)
    assert main(["report", str(runs), "--out", str(tmp_path / "from-folders")]) == 0
    assert main(["report", str(archive), "--out", str(tmp_path / "from-archive")]) == 0
    for name in ("table.md", "table.csv"):
        assert (tmp_path / "from-archive" / name).read_text() == (tmp_path / "from-folders" / name).read_text()
    (tmp_path / "bad.tar.gz").write_bytes(b"not a tar")
    capsys.readouterr()
    assert main(["report", str(tmp_path / "bad.tar.gz"), "--out", str(tmp_path / "r")]) == 2
    assert "bad.tar.gz is not a readable archive of run folders" in capsys.readouterr().err
