"""One name, one agent: an algorithm or variant name means the same config in `afterstate train`,
`afterstate sweep` and the report's label; keys a run would ignore are refused."""

import dataclasses

import pytest

from afterstate_rl.cli import _parser, _train_config
from afterstate_rl.run.config import RAY_ONLY_KEYS, ConfigError, RayConfig, RunConfig
from afterstate_rl.report import variant_label
from afterstate_rl.sweep import Grid, plan_sweep
from afterstate_rl.learners.algorithms import UnknownVariantError, algorithms, variant_keys, variant_table

VARIANTS = variant_table()

RECSIM = "afterstate_rl/RecSim-v0"


def env_of(name: str) -> str:
    return RECSIM if VARIANTS[name]["algo"] in ("dqn", "as-dqn") else "Pendulum-v1"


@pytest.mark.parametrize("name", list(VARIANTS))
def test_train_and_sweep_build_the_same_config_for_every_name(name, tmp_path):
    env = env_of(name)
    args = _parser().parse_args(["train", "--algo", name, "--env", env, "--seed", "3", "--no-progress", "--run-dir", str(tmp_path / "t")])
    trained, _, _ = _train_config(args)
    (trial,) = plan_sweep(Grid(algos=[name], envs={env: None}, seeds=[3]), tmp_path / "sweep")
    assert trained.to_flat() == trial.config.to_flat()
    # and the report labels the run by its name
    assert variant_label(trained.to_flat()).lower() == name


def test_a_bare_afterstate_name_is_the_papers_base_form_and_ar_is_named():
    assert RunConfig.from_flat({"algo": "as-sac"}).algo.reward_in_actor is False
    assert variant_keys("as-sac-ar")["reward_in_actor"] is True
    table = variant_table()  # now: a plugin module collected after this one registers more
    assert {table[n]["algo"] for n in table} == set(algorithms())


def test_an_unknown_name_suggests_the_close_ones(tmp_path):
    with pytest.raises(UnknownVariantError, match=r"unknown algorithm or variant 'SAC' \(did you mean sac"):
        variant_keys("SAC")
    args = _parser().parse_args(["train", "--algo", "as-sac-ra", "--run-dir", str(tmp_path / "t")])
    with pytest.raises(ConfigError, match=r"unknown algorithm or variant 'as-sac-ra' \(did you mean as-sac-ar"):
        _train_config(args)


def test_ray_only_keys_under_the_local_runtime_are_refused_by_name():
    with pytest.raises(ConfigError, match=r"max_model_lag=16 would be ignored: it applies to runtime: ray only"):
        RunConfig.from_flat({"runtime": "local", "max_model_lag": 16})
    with pytest.raises(ConfigError, match=r"num_workers=4, chunk_size=32 would be ignored: they apply to runtime: ray only"):
        RunConfig.from_flat({"num_workers": 4, "chunk_size": 32})
    assert RunConfig.from_flat({"runtime": "ray", "max_model_lag": 8, "num_workers": 4}).ray.num_workers == 4
    # every key of the Ray section is refused under runtime: local, each by name
    for key in RAY_ONLY_KEYS:
        value = RayConfig.__dataclass_fields__[key].default
        changed = {bool: lambda v: not v, int: lambda v: v + 8, float: lambda v: v + 1.0}.get(type(value), lambda v: "auto")(value)
        if key in ("envs_per_worker", "limiter_tolerance", "model_warmup_updates", "model_publish_every"):
            changed = 4 if key != "model_publish_every" else 8
        with pytest.raises(ConfigError, match=rf"{key}=.* would be ignored: it applies to runtime: ray only"):
            RunConfig.from_flat({key: changed})
    assert set(RAY_ONLY_KEYS) == {f.name for f in dataclasses.fields(RayConfig)} and "updates_per_step" not in RAY_ONLY_KEYS


def test_the_replay_ratio_has_one_name_in_both_runtimes():
    """updates_per_step is the replay ratio locally and, times batch_size, the Ray limiter's
    sampled transitions per inserted one; the retired key is refused with what replaced it."""
    config = RunConfig.from_flat({"runtime": "ray", "updates_per_step": 0.5, "batch_size": 64})
    assert config.ray_plan.limiter[0] == 32
    assert RunConfig.from_flat({"runtime": "ray", "rate_limiter": False}).ray_plan.limiter is None
    with pytest.raises(ConfigError, match="samples_per_insert is no longer a config key: .* set updates_per_step"):
        RunConfig.from_flat({"runtime": "ray", "samples_per_insert": 64})


def test_an_unknown_key_or_task_suggests_the_close_ones():
    with pytest.raises(ConfigError, match=r"unknown config key 'batchsize' \(did you mean batch_size or "):
        RunConfig.from_flat({"batchsize": 64})
    with pytest.raises(ConfigError, match=r"unknown task 'HalfCheetah-v9' \(did you mean HalfCheetah-v5"):
        RunConfig.from_flat({"env": "HalfCheetah-v9"})
