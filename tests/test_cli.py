"""The `afterstate` command line: every algorithm end to end, and every bad input's error."""

import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from afterstate_rl.cli import main, run_folder_name
from conftest import applicable, as_sets, as_sets as sets
from afterstate_rl.learners import ALGOS, AlgoConfig
from afterstate_rl.learners.config import cpu_has_bf16

# The DQN family runs on RecSim: test_recsim.py. MBPO's defaults are not tiny (a 7x200 ensemble, rollouts of 100K rows):
# tests/learners/test_mbpo.py trains mbpo and mbpo-as end to end on a cut of them.
ACTOR_CRITICS = [a for a in ALGOS if not AlgoConfig(algo=a).discrete and not AlgoConfig(algo=a).mbpo]

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("env", ["Pendulum-v1", "HalfCheetah-v5"])
@pytest.mark.parametrize("algo", ACTOR_CRITICS)
def test_every_algo_trains_end_to_end(algo, env, tiny, tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--algo", algo, "--env", env, "--steps", "300", "--seed", "0", "--run-dir", str(run), *sets(applicable({**tiny, "algo": algo}))]) == 0
    table = pq.read_table(run / "metrics.parquet").to_pylist()
    assert table[-1]["env_step"] == 300 and table[-1]["updates"] == 200  # 1 update per env step after warm-up
    assert table[-1]["critic_loss"] is not None and table[-1]["eval_return"] is not None
    if algo.startswith("as-"):
        assert table[-1]["dynamics_loss"] is not None
    assert (run / "config.yaml").is_file() and list((run / "checkpoints").iterdir())
    assert main(["eval", str(run), "--episodes", "2"]) == 0
    record = json.loads((run / "eval" / "checkpoint_step_000000000300.json").read_text())
    assert len(record["returns"]) == 2


def test_preset_and_overrides(tmp_path, tiny):
    run = tmp_path / "run"
    args = ["train", "--config", "configs/pendulum.yaml", "--steps", "200", "--run-dir", str(run), *sets(tiny), "--set", "batch_size=16"]
    assert main(args) == 0
    text = (run / "config.yaml").read_text()
    assert "batch_size: 16" in text and "max_episode_steps: 100" in text and "algo: as-sac" in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--algo", "ppo"], "unknown algorithm or variant 'ppo'; algorithms: sac, as-sac, td3, as-td3, ddpg, as-ddpg"),
        (["--env", "CartPole-v1"], "env 'CartPole-v1' has action space Discrete(2); continuous control needs a flat Box action"),
        (["--env", "HalfCheetah-v9"], "unknown task 'HalfCheetah-v9' (did you mean HalfCheetah-v5"),
        (["--env", "afterstate_rl/PaintGym-v0", "--algo", "as-ddpg", "--set", "dynamics_target=next_state"],
         "dynamics_target='next_state' is the state-vector world model's"),
        (["--algo", "sac", "--set", "dynamics_target=next_state"], "dynamics_target='next_state' would be ignored: it applies to as-sac, as-td3, as-ddpg and as-dqn only"),
        (["--set", "batch_sz=64"], "unknown config key 'batch_sz' (did you mean batch_size"),
        (["--set", "learning_rate=3e-4"], "unknown config key 'learning_rate' (did you mean actor_lr or critic_lr or model_lr?)"),
        (["--set", "learning_starts=100"], "unknown config key 'learning_starts' (did you mean warmup_steps?)"),
        (["--set", "batch_size=big"], "batch_size='big' is not an integer"),
        (["--set", "gamma=abc"], "gamma='abc' is not a number"),
        (["--set", "batch_size"], "expected KEY=VALUE"),
        (["--steps", "0"], "total_steps must be a positive integer, got 0"),
        (["--steps", "-10"], "total_steps must be a positive integer, got -10"),
        (["--set", "batch_size=512", "--set", "buffer_size=256"], "batch_size=512 is larger than buffer_size=256"),
        (["--env", "HalfCheetah-v5", "--set", "models=ground-truth"], "needs exact models"),
        (["--set", "critic_input=latents"], "critic_input='latents' is not one of"),
        (["--config", "nowhere.yaml"], "nowhere.yaml: no such file"),
        (["--set", "device=tpu"], "device='tpu' is not one of cpu, cuda, cuda:N, auto"),
        (["--runtime", "ray", "--set", "device=cuda"], "each learner runs on the device Ray assigns it"),
        (["--seed", "-1"], "seed must be an integer in [0, 2**32), got -1"),
        (["--algo", "sac", "--set", "critic_input=afterstate"], "critic_input='afterstate' would be ignored: it applies to as-sac, as-td3, as-ddpg, as-dqn and mbpo-as only"),
        (["--set", "canvas_size=32"], "canvas_size=32 would be ignored: it applies to env afterstate_rl/PaintGym-v0 only"),
        (["--algo", "td3", "--set", "init_alpha=0.5"], "init_alpha=0.5 would be ignored: it applies to sac, as-sac, mbpo and mbpo-as only"),
        (["--steps", "1000"], "warmup_steps=1000 must be < total_steps=1000"),
        (["--set", "hidden_sizes=[64,"], "the value is not valid YAML"),
        (["--set", "fp32_precision=tf32"], "fp32_precision='tf32' is not one of ieee, bf16, autocast-bf16"),
        *([(["--set", "fp32_precision=bf16", "--set", "device=cuda"], "fp32_precision='bf16' is oneDNN's CPU path"),
           (["--algo", "dqn", "--env", "afterstate_rl/RecSim-v0", "--set", "fp32_precision=bf16"], "fp32_precision='bf16' would be ignored")]
          if cpu_has_bf16() else
          [(["--set", "fp32_precision=bf16"], "fp32_precision='bf16' needs a CPU with bfloat16 matrix instructions")]),
    ],
)
def test_bad_input_fails_before_any_work(args, message, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--run-dir", str(run), *args]) == 2
    assert message in capsys.readouterr().err
    assert not run.exists()


def test_malformed_yaml_preset_is_reported_with_its_line(tmp_path, capsys):
    preset = tmp_path / "bad.yaml"
    preset.write_text("algo:\n  gamma: 0.99\n  batch_size: [256\n")
    assert main(["train", "--config", str(preset), "--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert f"{preset} is not valid YAML at line" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_version_and_help_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    from afterstate_rl import __version__

    assert capsys.readouterr().out.strip() == f"afterstate {__version__}"
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for default in ("(default as-sac)", "(default Pendulum-v1)", "(default 10000, or the preset's)", "(default 0)",
                    "(default local)", "(default 2)"):
        assert default in text, default


def test_help_lists_algos_and_tasks(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    assert "as-sac" in out and "Walker2d-v5" in out and "--set" in out


def test_existing_run_folder_is_not_overwritten(tmp_path, tiny, capsys):
    run = tmp_path / "run"
    assert main(["train", "--steps", "150", "--run-dir", str(run), *sets(tiny)]) == 0
    assert main(["train", "--steps", "150", "--run-dir", str(run), *sets(tiny)]) == 2
    assert "--resume" in capsys.readouterr().err


@pytest.mark.parametrize(
    "variant",
    [
        {"critic_input": "afterstate"},
        {"critic_input": "state-latent"},
        {"reward_in_actor": "false"},
        {"models": "ground-truth"},
        {"imagined_termination": "value"},
    ],
)
def test_afterstate_variants_train(variant, tiny, tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--algo", "as-sac", "--steps", "200", "--run-dir", str(run), *sets({**tiny, **variant})]) == 0
    assert pq.read_table(run / "metrics.parquet").to_pylist()[-1]["critic_loss"] is not None


def test_a_missing_gpu_is_reported_before_any_work(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    run = tmp_path / "run"
    assert main(["train", "--run-dir", str(run), "--set", "device=cuda"]) == 2
    assert "device='cuda' but this machine has 0 visible CUDA GPU(s)" in capsys.readouterr().err
    assert not run.exists()


@pytest.mark.parametrize(
    "env, expected",
    [
        ("afterstate_rl/PaintGym-v0", "as-sac-afterstate_rl-PaintGym-v0-s3-20250101-120000"),
        ("Pendulum-v1", "as-sac-Pendulum-v1-s3-20250101-120000"),
        ("ns\\odd:env id*?", "as-sac-ns-odd-env-id---s3-20250101-120000"),
    ],
)
def test_run_folder_name_is_one_flat_folder(env, expected):
    name = run_folder_name("as-sac", env, 3, "20250101-120000")
    assert name == expected
    assert "/" not in name and "\\" not in name and ":" not in name
    assert len((Path("runs") / name).parts) == 2


def test_default_run_folder_is_directly_under_runs(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--steps", "150", *sets(tiny)]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    assert run.is_dir() and run.name.startswith("as-sac-Pendulum-v1-s") and (run / "config.yaml").is_file()


def test_dry_run_prints_each_key_with_where_it_came_from_and_writes_nothing(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--algo", "as-sac-ar", "--config", "configs/pendulum.yaml", "--steps", "5000", "--set", "batch_size=64",
                 "--run-dir", str(run), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert not run.exists()
    lines = {line.split()[0]: line.split()[1:] for line in out.splitlines() if line.startswith("  ")}
    assert lines["batch_size"] == ["64", "--set"] and lines["reward_in_actor"] == ["true", "--algo", "as-sac-ar"]
    assert lines["total_steps"] == ["5000", "--steps"] and lines["num_envs"] == ["16", "preset", "configs/pendulum.yaml"]
    assert lines["tau"] == ["0.005", "default"]
    assert "canvas_size" not in lines and "epsilon_start" not in lines and "num_workers" not in lines  # keys this run does not read
    assert f"plan: train AS-SAC-AR (" in out and f"to 5000 env steps in {run}; runtime local" in out
    assert main(["train", "--algo", "td3", "--runtime", "ray", "--set", "num_workers=3", "--run-dir", str(run), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "actor env worker 2: CPU 0.25" in out and "actor policy learner" in out and "model learner" not in out
    assert not run.exists()


def test_config_lists_every_key_and_what_reads_it(capsys):
    from afterstate_rl.run.config import KEY_SECTION

    assert main(["config"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in lines]
    assert sorted(r[1] for r in rows) == sorted(KEY_SECTION)
    by_key = {r[1]: line for r, line in zip(rows, lines)}
    assert by_key["batch_size"].split()[:4] == ["algo", "batch_size", "int", "256"]
    assert by_key["init_alpha"].endswith("sac, as-sac, mbpo, mbpo-as: SAC: the temperature α at the start")
    assert by_key["max_model_lag"].split()[0] == "ray" and " runtime: ray: the policy learner's model has" in by_key["max_model_lag"]
    assert by_key["canvas_size"].split()[0] == "paint" and "env afterstate_rl/PaintGym-v0: canvas side in pixels" in by_key["canvas_size"]
    assert "rate_limiter" in by_key and "samples_per_insert" not in by_key  # the replay ratio has one name: updates_per_step
    assert main(["config", "--algo", "td3"]) == 0
    keys = {line.split()[1] for line in capsys.readouterr().out.splitlines()}
    assert "target_noise" in keys and "init_alpha" not in keys and "critic_input" not in keys


def test_readme_key_reference_is_what_afterstate_config_prints():
    """README's key reference is `afterstate config --markdown`, whose meanings are the comments
    beside the section dataclasses' fields: every key has one."""
    import subprocess
    import sys

    from afterstate_rl.run.config import describe_keys

    # a process of its own: an algorithm a test file registers (test_algorithm_plugin.py) is in this one's registry
    table = subprocess.run([sys.executable, "-m", "afterstate_rl", "config", "--markdown"], capture_output=True, text=True,
                           check=True).stdout
    assert table in (ROOT / "README.md").read_text()
    assert all(r["meaning"] for r in describe_keys()), [r["key"] for r in describe_keys() if not r["meaning"]]
    assert "| ray | `rate_limiter` | bool | `true` | runtime: ray |" in table


def test_the_edges_of_the_machine_are_one_line_errors_not_tracebacks(tiny, tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["train", "--algo", "sac", "--run-dir", str(blocker / "run"), "--steps", "3000"]) == 1  # a file where a folder goes
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and f"{blocker / 'run'}: Not a directory" in err
    assert main(["train", "--algo", "sac", "--set", "buffer_size=100000000000", "--run-dir", str(tmp_path / "big")]) == 2
    err = capsys.readouterr().err
    assert "of RAM: the replay" in err and "lower buffer_size (at most" in err and not (tmp_path / "big").exists()
    assert main(["train", "--algo", "sac", "--set", "num_envs=100000000", "--run-dir", str(tmp_path / "many")]) == 2
    assert "num_envs=100000000 is larger than buffer_size=500000" in capsys.readouterr().err


def test_eval_prints_its_result_before_it_writes(tiny, tmp_path, capsys):
    run = tmp_path / "run"
    flat = {k: v for k, v in tiny.items() if k != "model_hidden"}
    assert main(["train", "--algo", "sac", "--steps", "200", "--run-dir", str(run), *as_sets(flat)]) == 0
    shutil.rmtree(run / "eval")
    (run / "eval").write_text("")  # evaluations cannot be written there
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "1"]) == 1
    out, err = capsys.readouterr()
    assert f"{run} at env step 200: return" in out and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_an_unreachable_ray_address_fails_at_once_in_one_line_and_makes_no_folder(tmp_path, capsys):
    import time as clock

    run = tmp_path / "run"
    began = clock.monotonic()
    assert main(["train", "--algo", "sac", "--runtime", "ray", "--address", "127.0.0.1:1", "--set", "resource_wait_s=2",
                 "--run-dir", str(run)]) == 1
    err = capsys.readouterr().err
    assert clock.monotonic() - began < 30 and not run.exists()
    assert len(err.strip().splitlines()) == 1 and "no Ray cluster answers at address '127.0.0.1:1'" in err


def test_ctrl_c_while_the_run_is_built_says_nothing_trained(tmp_path, capsys, monkeypatch):
    from afterstate_rl.run import local

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(local.LocalRuntime, "__init__", interrupted)
    assert main(["train", "--algo", "sac", "--run-dir", str(tmp_path / "run"), "--steps", "3000"]) == 130
    err = capsys.readouterr().err
    assert "stopped before the run started" in err and "Traceback" not in err and "second interrupt" not in err


def test_every_other_library_name_points_at_keys_that_exist():
    from afterstate_rl.run.config import KEY_SECTION, OTHER_LIBRARIES_NAMES

    assert OTHER_LIBRARIES_NAMES and all(k not in KEY_SECTION for k in OTHER_LIBRARIES_NAMES)
    assert all(v in KEY_SECTION for names in OTHER_LIBRARIES_NAMES.values() for v in names)


def test_output_cut_short_by_its_reader_is_not_an_error():
    import subprocess
    import sys

    listing = subprocess.Popen([sys.executable, "-m", "afterstate_rl", "config"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    listing.stdout.close()  # before it writes (it is still importing): as `afterstate config | head -0` does
    assert listing.wait(timeout=60) == 0 and b"Broken pipe" not in listing.stderr.read()
