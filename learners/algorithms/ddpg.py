"""DDPG (Lillicrap et al. 2016) and AS-DDPG: a deterministic actor with Gaussian exploration
noise and one critic head, no target smoothing, an actor step per critic step. The rule is
`policy_learner.DeterministicRule` without noise or delay."""

from __future__ import annotations

from afterstate_rl.learners.algorithms.sac import afterstate_spec
from afterstate_rl.learners.algorithms.spec import ACTOR_KEYS, DETERMINISTIC_KEYS, AlgorithmSpec, plain_label
from afterstate_rl.learners.policy_learner import DeterministicRule


def ddpg_rule(config, actor, log_alpha, act_dim: int) -> DeterministicRule:
    return DeterministicRule(config, actor, 0.0, 1, heads=1)


KEYS = (*ACTOR_KEYS, *DETERMINISTIC_KEYS)
DDPG = AlgorithmSpec("ddpg", "ddpg", "DDPG: one critic head, a deterministic actor", KEYS, plain_label, rule=ddpg_rule)
AS_DDPG = afterstate_spec("as-ddpg", "ddpg", "AS-DDPG: DDPG with the afterstate critic (the paper's PaintGym agent)", KEYS, rule=ddpg_rule)
SPECS = (DDPG, AS_DDPG)
