"""The afterstate critic (the paper's method), shared by AS-SAC, AS-TD3, AS-DDPG, AS-DQN and
MBPO + AS: its keys, and the variant table of Table 2 for an afterstate actor-critic.

Q(s, a) = f_rew(s, a) + γ·V(s, f_trans(s, a)): the critic learns V of the afterstate by Eq. 2's
TD loss (`losses.afterstate_target`), the actor ascends Eq. 3 (`losses.afterstate_actor_loss`);
the critic is `policy_learner.AfterstateValue`, the DQN family's `candidate_learner`.
"""

from __future__ import annotations

from dataclasses import dataclass

from afterstate_rl.learners.algorithms.spec import AlgorithmSpec, afterstate_label, check_choice, key_names
from afterstate_rl.learners.world_model import DYNAMICS_TARGETS

CRITIC_INPUTS = ("state-afterstate", "afterstate", "state-latent", "latent")
MODELS = ("learned", "ground-truth")
IMAGINED_TERMINATIONS = ("known", "learned", "value")
MODEL_MAPS = ("stroke", "full", "mlp")  # PaintGym's cVAE decoders (learners/paint_model.py); mlp: the paper's D.3
MODEL_OBJECTIVES = ("hybrid", "elbo")  # PaintWorldModel losses: Sohn et al.'s hybrid, or the ELBO alone
REWARD_MODELS = ("exact", "learned")  # PaintWorldModel f_rew: the task's reward of the predicted canvas, or a learned net


@dataclass(frozen=True)
class AfterstateKeys:
    """What V sees, what the actor ascends, and the models f_trans and f_rew."""

    critic_input: str = "state-afterstate"  # what V sees: state-afterstate V(s, s₁), afterstate V(s₁), state-latent V(s, z), latent V(z)
    reward_in_actor: bool = False  # AR: the actor ascends f_rew + γV (Eq. 3 as written); false: γV alone, the paper's "Ours"
    models: str = "learned"  # f_trans and f_rew: learned on replay, or ground-truth (GT: the task's exact models)
    imagined_termination: str = "known"  # at imagined next states: known (the task's termination function), learned (a classifier), value (V alone)
    model_lr: float = 1e-3  # Adam learning rate of the learned models (f_trans, f_rew; MBPO's ensemble)
    model_hidden: int = 256  # hidden width of the learned world model
    model_latent: int = 32  # the dynamics encoder's latent z (Latent variants; PaintGym's cVAE latent)
    dynamics_target: str = "delta"  # the MLP world model's output: "delta" (Δs = s₁ − s) or "next_state" (s₁, the paper's D.2)

    def check(self) -> None:
        check_choice("critic_input", self.critic_input, CRITIC_INPUTS)
        check_choice("models", self.models, MODELS)
        check_choice("imagined_termination", self.imagined_termination, IMAGINED_TERMINATIONS)
        check_choice("dynamics_target", self.dynamics_target, DYNAMICS_TARGETS)
        for name in ("model_hidden", "model_latent"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.model_lr <= 0:
            raise ValueError(f"model_lr must be > 0, got {self.model_lr}")


@dataclass(frozen=True)
class PaintModelKeys:
    """PaintGym's learned world model (read only on PaintGym with learned models: afterstate_rl.run.config checks the task)."""

    model_maps: str = "stroke"  # PaintGym's cVAE decoder: "stroke" (opacity by pixel shuffle, one colour), the first, "full", or "mlp" (the paper's D.3: every pixel from an MLP)
    model_objective: str = "hybrid"  # PaintGym's cVAE loss: "hybrid" (ELBO + the z = 0 prediction's BCE) or "elbo"
    reward_model: str = "exact"  # PaintGym's f_rew: "exact" (the task's reward of the predicted canvas) or "learned" (D.3)

    def check(self) -> None:
        check_choice("model_maps", self.model_maps, MODEL_MAPS)
        check_choice("model_objective", self.model_objective, MODEL_OBJECTIVES)
        check_choice("reward_model", self.reward_model, REWARD_MODELS)


# Groups of AfterstateKeys by what reads them (a spec's `keys` is a sum of groups).
AFTERSTATE_KEYS = ("critic_input",)  # what V sees
AFTERSTATE_ACTOR_KEYS = ("reward_in_actor", "imagined_termination")  # an afterstate actor's objective
WORLD_MODEL_KEYS = ("models", "model_hidden", "model_latent", "model_lr")  # f_trans and f_rew, learned or ground truth
MLP_WORLD_MODEL_KEYS = ("dynamics_target",)  # the MLP WorldModel's target: the state-vector actor-critics' and AS-DQN's (its user part)
PAINT_MODEL_KEYS = key_names(PaintModelKeys)
assert set(AFTERSTATE_KEYS + AFTERSTATE_ACTOR_KEYS + WORLD_MODEL_KEYS + MLP_WORLD_MODEL_KEYS) == set(key_names(AfterstateKeys))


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
