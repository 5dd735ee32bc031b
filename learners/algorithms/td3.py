"""TD3 (Fujimoto et al. 2018) and AS-TD3: a deterministic actor with Gaussian exploration noise,
twin critics, clipped target-policy smoothing, a delayed actor and targets. The rule is
`policy_learner.DeterministicRule` with its smoothing noise, delay and two heads."""

from __future__ import annotations

from afterstate_rl.learners.algorithms.sac import afterstate_spec
from afterstate_rl.learners.algorithms.spec import ACTOR_KEYS, DETERMINISTIC_KEYS, TD3_KEYS, AlgorithmSpec, plain_label
from afterstate_rl.learners.policy_learner import DeterministicRule


def td3_rule(config, actor, log_alpha, act_dim: int) -> DeterministicRule:
    return DeterministicRule(config, actor, config.target_noise, config.policy_delay, heads=2)


KEYS = (*ACTOR_KEYS, *DETERMINISTIC_KEYS, *TD3_KEYS)
TD3 = AlgorithmSpec("td3", "td3", "TD3: twin critics, a deterministic actor, target smoothing and a delayed actor", KEYS,
                    plain_label, rule=td3_rule)
AS_TD3 = afterstate_spec("as-td3", "td3", "AS-TD3: TD3 with the afterstate critic", KEYS, rule=td3_rule)
SPECS = (TD3, AS_TD3)
