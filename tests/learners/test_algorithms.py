"""The algorithm registry (learners.algorithms): every built-in algorithm's spec, its keys and
its learners."""

import dataclasses

import pytest

from afterstate_rl.run.config import RunConfig
from afterstate_rl.envs import task_kind
from afterstate_rl.learners import AlgoConfig, build
from afterstate_rl.learners.algorithms import COMMON_KEYS, Learner, UnknownVariantError, algorithm_spec, algorithms, readers

RECSIM = "afterstate_rl/RecSim-v0"


def test_every_algorithm_key_is_read_by_some_algorithm_and_every_spec_key_exists():
    fields = {f.name for f in dataclasses.fields(AlgoConfig)} - {"options"}
    assert [k for k in fields if not readers(k)] == []  # a key no algorithm reads could never be set
    for spec in algorithms().values():
        assert set(spec.keys) <= fields and set(COMMON_KEYS) <= fields, spec.name


@pytest.mark.parametrize("name", [n for n in algorithms() if algorithms()[n].data_model is None])
def test_the_learners_of_every_algorithm_are_learners(name):
    run = RunConfig.from_flat({"algo": name, "env": RECSIM if algorithm_spec(name).discrete else "Pendulum-v1"})
    config, kind = dataclasses.replace(run.algo, hidden_sizes=(8,), model_hidden=8), task_kind(run.task, 0)
    agent = build(config, kind.obs_shape, kind.act_dim, kind.spec)
    learners = [agent.policy_learner, *([agent.model_learner] if agent.model_learner is not None else [])]
    for learner in learners:
        assert isinstance(learner, Learner), type(learner).__name__
        assert not learner.needs or callable(getattr(learner, "load_model", None))
    assert agent.policy_learner.publishes == "actor" and (agent.model_learner is None or agent.model_learner.publishes == "model")
    assert (agent.model_learner is not None) == config.learned_models


def test_a_module_prefix_that_cannot_be_imported_is_one_clear_error():
    with pytest.raises(UnknownVariantError, match=r"module 'no_such_module' cannot be imported .*importable in every process"):
        algorithm_spec("no_such_module:sac")
    with pytest.raises(UnknownVariantError, match=r"unknown algorithm or variant 'sak' \(did you mean sac"):
        algorithm_spec("sak")
