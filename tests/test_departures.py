"""The departures ledger: complete for the presets named for the paper, in README, and printed
under every report table for the runs it summarises."""

from pathlib import Path

import pytest

from afterstate_rl.run.config import ConfigError, RunConfig, read_yaml_config
from afterstate_rl.departures import Departure, Ledger, departures_markdown, ledger_markdown, load_ledger

ROOT = Path(__file__).resolve().parents[1]
MUJOCO = ("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Humanoid-v5", "Pusher-v5", "Reacher-v5", "Swimmer-v5", "Walker2d-v5")
# Keys that say how a run is driven and recorded, not what it learns.
NOT_METHOD = {"env", "algo", "eval_interval", "eval_episodes", "log_interval", "checkpoint_interval", "keep_checkpoints",
              "torch_threads", "device", "progress"}
# The paper's own form of the afterstate agent (Table 2's "Ours").
PAPER_FORM = {"reward_in_actor": False, "critic_input": "state-afterstate", "models": "learned"}


def test_every_entry_says_what_the_paper_does_what_this_does_why_and_what_was_measured():
    ledger = load_ledger()
    assert len(ledger.departures) >= 15 and len({d.id for d in ledger.departures}) == len(ledger.departures)
    for d in ledger.departures:
        assert all(isinstance(t, str) and len(t) > 10 for t in (d.paper, d.here, d.why, d.measured)), d.id


@pytest.mark.parametrize("preset", ["pendulum-paper", "mujoco-paper"])
def test_a_preset_named_for_the_paper_sets_nothing_unlisted_that_is_not_the_papers(preset):
    ledger = load_ledger()
    flat = read_yaml_config(ROOT / "configs" / f"{preset}.yaml")
    env = RunConfig.from_flat(flat).task.env
    table4 = ledger.paper_table4["mujoco" if env in MUJOCO else env]
    unlisted = []
    for key, value in flat.items():
        if key in NOT_METHOD or PAPER_FORM.get(key, object()) == value:
            continue
        if key in table4 and value == table4[key]:
            continue
        if key not in ledger.keys():
            unlisted.append(f"{key}={value!r}" + (f" (Table 4: {table4[key]!r})" if key in table4 else " (not in Table 4)"))
    assert not unlisted, f"configs/{preset}.yaml sets values the paper does not give and configs/departures.yaml does not list: {unlisted}"


def test_readme_shows_the_ledger_as_it_is():
    assert ledger_markdown(load_ledger()) in (ROOT / "README.md").read_text()


def test_a_departure_is_active_only_where_it_applies_and_the_run_is_not_at_the_papers_value():
    ledger = load_ledger()
    ids = lambda flat: {d.id for d in ledger.active(flat)}  # noqa: E731
    ours = ids({"algo": "as-sac", "env": "Hopper-v5"})
    assert {"imagined-termination-known", "delta-state-dynamics", "update-ratio"} <= ours
    assert "imagined-termination-known" not in ids({"algo": "as-sac", "env": "Hopper-v5", "imagined_termination": "value"})
    general = ids({"algo": "as-sac", "env": "InvertedPendulum-v5"})  # no known function: the learned classifier, its own entry
    assert "imagined-termination-learned" in general and "imagined-termination-known" not in general
    assert "imagined-termination-learned" not in ours
    assert not {"imagined-termination-known", "delta-state-dynamics", "model-learning-rate"} & ids({"algo": "sac", "env": "Hopper-v5"})
    paint = {"algo": "as-ddpg", "env": "afterstate_rl/PaintGym-v0", "action_penalty": 0.01}
    assert {"paint-exact-reward", "paint-hybrid-objective", "paint-action-penalty"} <= ids(paint)
    assert "imagined-termination-known" not in ids(paint)  # no health check to mask with
    paper_paint = ids({**paint, "reward_model": "learned", "model_objective": "elbo", "action_penalty": 0.0})
    assert not {"paint-exact-reward", "paint-hybrid-objective", "paint-action-penalty"} & paper_paint
    assert "wgan-discriminator" in ids({**paint, "reward": "wgan"}) and "wgan-discriminator" not in ids(paint)
    assert "delta-state-dynamics" not in ids(paint)  # the cVAE predicts the canvas itself
    assert "ant-observation" in ids({"algo": "sac", "env": "Ant-v5"}) and "mbpo-hopper-settings" in ids({"algo": "mbpo", "env": "Hopper-v5"})


def test_the_report_lists_the_departures_of_its_runs(tmp_path):
    from test_report import write_run

    from afterstate_rl.report import write_report

    write_run(tmp_path / "a", "Hopper-v5", "as-sac", 0, (10.0, 20.0, 30.0))
    write_run(tmp_path / "b", "Hopper-v5", "as-sac", 1, (10.0, 20.0, 30.0), imagined_termination="value")
    write_run(tmp_path / "c", "Hopper-v5", "sac", 0, (10.0, 20.0, 30.0))
    write_report([tmp_path / "a", tmp_path / "b", tmp_path / "c"], tmp_path / "out")
    table = (tmp_path / "out" / "table.md").read_text()
    assert "Departures from the paper in these runs" in table
    assert "**imagined-termination-known** (1 of 3 runs)" in table and "**delta-state-dynamics** (2 of 3 runs)" in table
    assert "**update-ratio** (3 of 3 runs)" in table and "paint-" not in table
    assert "imagined-termination-known" in (tmp_path / "out" / "report.md").read_text()


def test_a_malformed_ledger_is_refused_naming_the_entry(tmp_path):
    bad = tmp_path / "ledger.yaml"
    bad.write_text("departures:\n  - id: x\n    paper: p\n")
    with pytest.raises(ConfigError, match=r"ledger.yaml: departure 0 \('x'\) is malformed"):
        load_ledger(bad)
    bad.write_text("departures:\n  - {id: y, paper: p, here: h, why: w, key: no_such_key, value: 1, paper_value: 2, measured: m}\n")
    with pytest.raises(ConfigError, match="departure y names unknown config keys no_such_key"):
        load_ledger(bad)
    only_as = Ledger((Departure("z", "p", "h", "w", None, None, None, "m", applies={"algo": ["as-sac"]}),), {})
    assert departures_markdown([{"algo": "sac"}], only_as) == "Departures from the paper in these runs: none listed in configs/departures.yaml.\n"
