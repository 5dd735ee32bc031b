"""MBPO (Janner et al. 2019) and MBPO + AS: SAC on a mix of real and imagined transitions from
branched rollouts of a Gaussian ensemble; `mbpo-as` gives its SAC the afterstate critic, which
imagines with the ensemble's elite mean. The agent and model learner are `learners.mbpo`."""

from __future__ import annotations

from afterstate_rl.learners.algorithms.sac import sac_rule
from afterstate_rl.learners.algorithms.spec import (ACTOR_KEYS, AFTERSTATE_ACTOR_KEYS, AFTERSTATE_KEYS, MBPO_KEYS, SAC_KEYS,
                                                    AlgorithmSpec, afterstate_label, plain_label)
from afterstate_rl.learners.mbpo import MBPOModelLearner


def mbpo_data_model(config, obs_dim: int, act_dim: int, task, actor, device: str) -> MBPOModelLearner:
    return MBPOModelLearner(config, obs_dim, act_dim, task, actor, device)


def check_mbpo_as(config) -> None:
    if config.critic_input in ("state-latent", "latent"):
        raise ValueError(f"critic_input={config.critic_input!r} needs a dynamics encoder's latent, which MBPO's Gaussian ensemble "
                         "does not have; mbpo-as takes state-afterstate or afterstate")


KEYS = (*ACTOR_KEYS, *SAC_KEYS, *MBPO_KEYS)
MBPO = AlgorithmSpec("mbpo", "mbpo", "MBPO: SAC on real and branched-rollout data of a Gaussian ensemble", KEYS, plain_label,
                     rule=sac_rule, stochastic_actor=True, data_model=mbpo_data_model)
MBPO_AS = AlgorithmSpec("mbpo-as", "mbpo", "MBPO + AS: MBPO whose SAC has the afterstate critic on the ensemble's elite mean",
                        (*KEYS, *AFTERSTATE_KEYS, *AFTERSTATE_ACTOR_KEYS), afterstate_label, rule=sac_rule, stochastic_actor=True,
                        afterstate=True, data_model=mbpo_data_model, check=check_mbpo_as,
                        variants={"mbpo-as": {"reward_in_actor": False}, "mbpo-as-ar": {"reward_in_actor": True}})
SPECS = (MBPO, MBPO_AS)
