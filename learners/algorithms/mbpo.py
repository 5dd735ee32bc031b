"""MBPO (Janner et al. 2019) and MBPO + AS: SAC on a mix of real and imagined transitions from
branched rollouts of a Gaussian ensemble; `mbpo-as` gives its SAC the afterstate critic, which
imagines with the ensemble's elite mean. The agent and model learner are `learners.mbpo`."""

from __future__ import annotations

from dataclasses import dataclass

from afterstate_rl.learners.algorithms.afterstate import AFTERSTATE_ACTOR_KEYS, AFTERSTATE_KEYS
from afterstate_rl.learners.algorithms.sac import SAC_KEYS, sac_rule
from afterstate_rl.learners.algorithms.spec import ACTOR_KEYS, AlgorithmSpec, afterstate_label, key_names, plain_label
from afterstate_rl.learners.mbpo import MBPOModelLearner


@dataclass(frozen=True)
class MBPOKeys:
    """MBPO's model and rollouts (mbpo, mbpo-as; Janner et al. 2019, the defaults of its PyTorch
    port Xingyu-Lin/mbpo_pytorch): ensemble_size Gaussian networks of 4 × ensemble_hidden, refitted
    every model_train_every env steps, the `elites` best on held-out MSE rolling out
    rollout_batch_size real start states for k steps, k by rollout_schedule over epochs of
    epoch_length env steps; the model buffer keeps model_retain_epochs epochs of rollouts; policy
    batches are real_ratio real. Their SAC is sac's; model_lr is the ensemble's."""

    ensemble_size: int = 7  # MBPO: Gaussian dynamics-and-reward networks
    elites: int = 5  # MBPO: members with the lowest held-out MSE, the ones rollouts sample from
    ensemble_hidden: int = 200  # MBPO: width of each member's 4 hidden layers
    model_train_every: int = 250  # MBPO: env steps between two model fits (each followed by a rollout)
    model_max_epochs: int | None = None  # MBPO: cap on epochs per fit (null: early stopping alone, as the original)
    rollout_batch_size: int = 100_000  # MBPO: real start states per rollout
    rollout_schedule: tuple[int, ...] | None = None  # MBPO: [min_epoch, max_epoch, min_length, max_length]; null: the task's (learners.mbpo)
    epoch_length: int = 1_000  # MBPO: env steps per epoch (the schedule's unit)
    model_retain_epochs: int = 1  # MBPO: the model buffer holds this many epochs of rollouts
    real_ratio: float = 0.05  # MBPO: share of real transitions in each policy batch

    def check(self) -> None:
        for name in ("ensemble_size", "elites", "ensemble_hidden", "model_train_every", "rollout_batch_size", "epoch_length",
                     "model_retain_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.elites > self.ensemble_size:
            raise ValueError(f"elites={self.elites} must be <= ensemble_size={self.ensemble_size}")
        if self.model_max_epochs is not None and self.model_max_epochs < 1:
            raise ValueError(f"model_max_epochs must be >= 1 or null, got {self.model_max_epochs}")
        if not 0.0 <= self.real_ratio <= 1.0:
            raise ValueError(f"real_ratio must be in [0, 1], got {self.real_ratio}")
        if self.rollout_schedule is not None:
            schedule = self.rollout_schedule
            if len(schedule) != 4 or schedule[0] < 0 or schedule[1] < schedule[0] or schedule[2] < 1 or schedule[3] < 1:
                raise ValueError(f"rollout_schedule={list(schedule)} must be [min_epoch, max_epoch, min_length, max_length] with "
                                 "0 <= min_epoch <= max_epoch and lengths >= 1, e.g. Hopper's [20, 100, 1, 15]")


MBPO_KEYS = ("model_lr", *key_names(MBPOKeys))  # model_lr: the world models' key (AfterstateKeys), here the ensemble's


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
