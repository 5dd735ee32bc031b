"""Networks, world models, the learner objects and the update rules of every algorithm."""

from afterstate_rl.learners.agent import Agent, build, make_model_learner, make_policy, make_policy_learner
from afterstate_rl.learners.batch import Batch, BatchError
from afterstate_rl.learners.algorithms import AlgorithmSpec, algorithm_spec, register, variant_keys
from afterstate_rl.learners.algorithms import algorithms as _registered
from afterstate_rl.learners.config import AlgoConfig
from afterstate_rl.learners.mbpo import MBPOAgent
from afterstate_rl.learners.model_learner import ModelLearner
from afterstate_rl.learners.optim import configure_torch
from afterstate_rl.learners.policy_learner import Policy, PolicyLearner

ALGOS = tuple(_registered())  # the built-in algorithms; learners.algorithms.algorithms() adds those registered since

__all__ = ["ALGOS", "Agent", "AlgoConfig", "AlgorithmSpec", "Batch", "BatchError", "MBPOAgent", "ModelLearner", "Policy", "PolicyLearner", "algorithm_spec",
           "build", "configure_torch", "make_model_learner", "make_policy", "make_policy_learner", "register", "variant_keys"]
