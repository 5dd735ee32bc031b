"""DDPG (Lillicrap et al. 2016) and AS-DDPG: a deterministic actor with Gaussian exploration
noise and one critic head, no target smoothing, an actor step per critic step. The rule is
`policy_learner.DeterministicRule` without noise or delay."""

from __future__ import annotations

from dataclasses import dataclass

from afterstate_rl.learners.algorithms.afterstate import afterstate_spec
from afterstate_rl.learners.algorithms.spec import ACTOR_KEYS, AlgorithmSpec, key_names, plain_label
from afterstate_rl.learners.policy_learner import DeterministicRule


@dataclass(frozen=True)
class DeterministicKeys:
    """A deterministic actor's exploration and its pre-tanh penalty (read by td3, ddpg, as-td3 and as-ddpg).

    action_penalty keeps the actor off the tanh bounds, where its gradient vanishes: on PaintGym
    an actor whose opacity saturates at 0 paints nothing, gets no colour or position gradient,
    and stays there (BENCHMARKS.md). 0 (off) elsewhere.
    """

    exploration_noise: float = 0.1  # TD3/DDPG: std of Gaussian noise on normalised actions
    action_penalty: float = 0.0  # TD3/DDPG: weight λ of λ·mean(u²) on the actor's pre-tanh output u (0: off)

    def check(self) -> None:
        if self.action_penalty < 0:
            raise ValueError(f"action_penalty={self.action_penalty} must be >= 0")


DETERMINISTIC_KEYS = key_names(DeterministicKeys)


def ddpg_rule(config, actor, log_alpha, act_dim: int) -> DeterministicRule:
    return DeterministicRule(config, actor, 0.0, 1, heads=1)


KEYS = (*ACTOR_KEYS, *DETERMINISTIC_KEYS)
DDPG = AlgorithmSpec("ddpg", "ddpg", "DDPG: one critic head, a deterministic actor", KEYS, plain_label, rule=ddpg_rule)
AS_DDPG = afterstate_spec("as-ddpg", "ddpg", "AS-DDPG: DDPG with the afterstate critic (the paper's PaintGym agent)", KEYS, rule=ddpg_rule)
SPECS = (DDPG, AS_DDPG)
