"""TD3 (Fujimoto et al. 2018) and AS-TD3: a deterministic actor with Gaussian exploration noise,
twin critics, clipped target-policy smoothing, a delayed actor and targets. The rule is
`policy_learner.DeterministicRule` with its smoothing noise, delay and two heads."""

from __future__ import annotations

from dataclasses import dataclass

from afterstate_rl.learners.algorithms.afterstate import afterstate_spec
from afterstate_rl.learners.algorithms.ddpg import DETERMINISTIC_KEYS
from afterstate_rl.learners.algorithms.spec import ACTOR_KEYS, AlgorithmSpec, key_names, plain_label
from afterstate_rl.learners.policy_learner import DeterministicRule


@dataclass(frozen=True)
class TD3Keys:
    """TD3's target policy smoothing and delayed actor (read by td3 and as-td3)."""

    target_noise: float = 0.2  # TD3: std of the target policy smoothing noise
    target_noise_clip: float = 0.5  # TD3: the smoothing noise is clipped to ± this
    policy_delay: int = 2  # TD3: critic updates per actor update (SAC and DDPG update the actor every step)

    def check(self) -> None:
        if self.policy_delay < 1:
            raise ValueError(f"policy_delay must be >= 1, got {self.policy_delay}")


TD3_KEYS = key_names(TD3Keys)


def td3_rule(config, actor, log_alpha, act_dim: int) -> DeterministicRule:
    return DeterministicRule(config, actor, config.target_noise, config.policy_delay, heads=2)


KEYS = (*ACTOR_KEYS, *DETERMINISTIC_KEYS, *TD3_KEYS)
TD3 = AlgorithmSpec("td3", "td3", "TD3: twin critics, a deterministic actor, target smoothing and a delayed actor", KEYS,
                    plain_label, rule=td3_rule)
AS_TD3 = afterstate_spec("as-td3", "td3", "AS-TD3: TD3 with the afterstate critic", KEYS, rule=td3_rule)
SPECS = (TD3, AS_TD3)
