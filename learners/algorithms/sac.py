"""SAC (Haarnoja et al. 2018) and AS-SAC, the paper's method: a squashed-Gaussian actor, twin
critics, the temperature α tuned to a target entropy. The rule is `policy_learner.SACRule`; the
afterstate critic `policy_learner.AfterstateValue`; the maths `losses` (Eq. 2, Eq. 3)."""

from __future__ import annotations

from dataclasses import dataclass

from afterstate_rl.learners.algorithms.afterstate import afterstate_spec
from afterstate_rl.learners.algorithms.spec import ACTOR_KEYS, AlgorithmSpec, key_names, plain_label
from afterstate_rl.learners.policy_learner import SACRule


@dataclass(frozen=True)
class SACKeys:
    """SAC's temperature (read by sac, as-sac, mbpo and mbpo-as)."""

    alpha_lr: float = 1e-3  # SAC: Adam learning rate of the temperature log α
    init_alpha: float = 1.0  # SAC: the temperature α at the start
    target_entropy: float | None = None  # SAC: the entropy α is tuned to; null: −act_dim

    def check(self) -> None:
        for name in ("alpha_lr", "init_alpha"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


SAC_KEYS = key_names(SACKeys)


def sac_rule(config, actor, log_alpha, act_dim: int) -> SACRule:
    return SACRule(config, actor, log_alpha, act_dim)


SAC = AlgorithmSpec("sac", "sac", "SAC: twin critics, a squashed-Gaussian actor, a tuned temperature", (*ACTOR_KEYS, *SAC_KEYS),
                    plain_label, rule=sac_rule, stochastic_actor=True)
AS_SAC = afterstate_spec("as-sac", "sac", "AS-SAC: SAC with the afterstate critic Q(s, a) = f_rew(s, a) + γ·V(s, f_trans(s, a))",
                         (*ACTOR_KEYS, *SAC_KEYS), rule=sac_rule, stochastic_actor=True)
SPECS = (SAC, AS_SAC)
