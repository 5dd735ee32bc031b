"""SAC (Haarnoja et al. 2018) and AS-SAC, the paper's method: a squashed-Gaussian actor, twin
critics, the temperature α tuned to a target entropy. The rule is `policy_learner.SACRule`; the
afterstate critic `policy_learner.AfterstateValue`; the maths `losses` (Eq. 2, Eq. 3)."""

from __future__ import annotations

from afterstate_rl.learners.algorithms.spec import (ACTOR_KEYS, AFTERSTATE_ACTOR_KEYS, AFTERSTATE_KEYS, MLP_WORLD_MODEL_KEYS, PAINT_MODEL_KEYS,
                                                    SAC_KEYS, WORLD_MODEL_KEYS, AlgorithmSpec, afterstate_label, plain_label)
from afterstate_rl.learners.policy_learner import SACRule


def sac_rule(config, actor, log_alpha, act_dim: int) -> SACRule:
    return SACRule(config, actor, log_alpha, act_dim)


def afterstate_variants(ar: bool = True, world_model: bool = True) -> dict[str, dict]:
    """Table 2's columns for an afterstate actor-critic: the bare name is "Ours" (state and
    afterstate input, learned models, no reward in the actor); `-ar` adds f_rew to the actor's
    objective (Eq. 3 as written), `-singleinput` V(s₁), `-latent` V(s, z), `-gt` the task's
    exact models."""
    table: dict[str, dict] = {"": {"reward_in_actor": False}}
    if ar:
        table["-ar"] = {"reward_in_actor": True}
    table["-singleinput"] = {"reward_in_actor": False, "critic_input": "afterstate"}
    if world_model:
        table["-latent"] = {"reward_in_actor": False, "critic_input": "state-latent"}
        table["-gt"] = {"reward_in_actor": False, "models": "ground-truth"}
        table["-ar-gt"] = {"reward_in_actor": True, "models": "ground-truth"}
    return table


def afterstate_spec(name: str, family: str, summary: str, keys: tuple[str, ...], **kw) -> AlgorithmSpec:
    """An afterstate actor-critic: its family's keys, the afterstate and world-model keys, Table 2's variants."""
    variants = {f"{name}{suffix}" if suffix else name: keys_ for suffix, keys_ in afterstate_variants().items()}
    bare = variants.pop(name)
    return AlgorithmSpec(name, family, summary,
                         (*keys, *AFTERSTATE_KEYS, *AFTERSTATE_ACTOR_KEYS, *WORLD_MODEL_KEYS, *MLP_WORLD_MODEL_KEYS, *PAINT_MODEL_KEYS),
                         afterstate_label, afterstate=True, variants={name: bare, **variants}, **kw)


SAC = AlgorithmSpec("sac", "sac", "SAC: twin critics, a squashed-Gaussian actor, a tuned temperature", (*ACTOR_KEYS, *SAC_KEYS),
                    plain_label, rule=sac_rule, stochastic_actor=True)
AS_SAC = afterstate_spec("as-sac", "sac", "AS-SAC: SAC with the afterstate critic Q(s, a) = f_rew(s, a) + γ·V(s, f_trans(s, a))",
                         (*ACTOR_KEYS, *SAC_KEYS), rule=sac_rule, stochastic_actor=True)
SPECS = (SAC, AS_SAC)
