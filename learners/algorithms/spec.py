"""What an algorithm is to the rest of the package: one `AlgorithmSpec`, registered by name.

A spec says which config keys the algorithm reads (every other algorithm key set to a
non-default value is refused for it), how its policy learner acts and updates (the actor-critic
rule), which learners it needs, its variant table (name → keys; each variant's report label is
the spec's `label` of those keys) and the family a report compares it within. The command line,
the sweep, the config checks and the report all read the registry (`learners.algorithms`), so
an algorithm added in a module of its own, with `register`, is trainable, sweepable, refused
the keys it does not read and labelled in reports without another file changing.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, Callable, Mapping, Protocol, runtime_checkable

from afterstate_rl.envs.paint import ENV_ID as PAINT_ENV_ID

if TYPE_CHECKING:
    import torch
    from torch import nn

    from afterstate_rl.learners.batch import Batch

# Algorithm keys every algorithm reads (declared in learners.config.AlgoConfig); never refused.
COMMON_KEYS = ("algo", "gamma", "tau", "batch_size", "critic_lr", "hidden_sizes", "encoder")
FP32_PRECISIONS = ("ieee", "bf16", "autocast-bf16")  # torch's names (torch.backends.mkldnn.matmul.fp32_precision), and autocast


def key_names(*sections: type) -> tuple[str, ...]:
    """The keys a key section (a dataclass of an algorithm family's keys) declares, in order."""
    return tuple(f.name for section in sections for f in fields(section))


def check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not one of {', '.join(allowed)}")


@dataclass(frozen=True)
class ActorKeys:
    """The keys of an actor network and its learners (the actor-critics: SAC, TD3, DDPG, MBPO)."""

    actor_lr: float = 1e-3  # Adam learning rate of the actor
    # How the policy and model learners' float32 matmuls and convolutions compute: "ieee" exactly,
    # or "bf16" (CPU only: oneDNN rounds their inputs to bfloat16 and accumulates in float32, on AMX /
    # AVX512-BF16; the CPU counterpart of a GPU's TF32). Weights, optimizer state and every other op
    # stay float32. "autocast-bf16" (CPU only, the same instructions): torch.autocast, whose matmul
    # and convolution outputs and the activations between them are bfloat16 (learners.optim).
    # MBPO's ensemble fits and rollouts and the DQN family compute in ieee.
    fp32_precision: str = "ieee"  # the learners' float32 matmuls: ieee (exact), bf16 or autocast-bf16 (CPUs with AMX / AVX512-BF16)

    def check(self) -> None:
        check_choice("fp32_precision", self.fp32_precision, FP32_PRECISIONS)
        if self.actor_lr <= 0:
            raise ValueError(f"actor_lr must be > 0, got {self.actor_lr}")


ACTOR_KEYS = key_names(ActorKeys)

AlgoConfig = Any  # learners.config.AlgoConfig, which reads this registry (an import here would be a circle)
Settings = Callable[[str], Any]  # key -> the run's value (its default where not set)
Metrics = dict[str, "torch.Tensor"]


class Rule(Protocol):
    """An actor-critic rule (learners.policy_learner): how a′ is drawn for the target, how the
    actor acts inside its loss, which critic head it ascends, what follows an actor step."""

    heads: int  # critic heads (2: twin Q, 1: DDPG)
    actor_every: int  # critic steps per actor step

    def alpha(self) -> "torch.Tensor | float": ...
    def next_action(self, next_obs: "torch.Tensor") -> tuple["torch.Tensor", Any]: ...
    def actor_action(self, obs: "torch.Tensor") -> tuple["torch.Tensor", Any, Any]: ...
    def ascended(self, values: "torch.Tensor") -> "torch.Tensor": ...
    def after_actor_step(self, log_prob: Any, metrics: Metrics) -> None: ...
    def modules(self) -> dict[str, "nn.Module"]: ...
    def optimizers(self) -> dict[str, "torch.optim.Optimizer"]: ...


RuleFactory = Callable[[AlgoConfig, "nn.Module", "torch.Tensor", int], Rule]  # (config, actor, log α, act_dim)


@runtime_checkable
class Learner(Protocol):
    """A policy or model learner as both runtimes drive it: the local runtime calls `update` in
    one process; on Ray each learner lives in an actor that samples, updates and publishes
    `weights()` under the name `publishes`. A learner whose `needs` names the model learner's
    publication ("model") also has `load_model(state)`, which the actor calls with each newer one."""

    updates: int
    publishes: str  # "actor" (the acting module env workers load) or "model"
    needs: tuple[str, ...]

    def update(self, batch: "Batch") -> Metrics: ...
    def weights(self) -> dict: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


@runtime_checkable
class DataModel(Protocol):
    """A model learner that refits on the whole replay and supplies imagined transitions to the
    policy learner's batches (MBPO's ensemble and model buffer, learners.mbpo.MBPOModelLearner).
    On the Ray runtime it has an actor of its own: once the replay holds `next_fit_at(min_size)`
    transitions it fits on all of them and rolls out with the newest published actor, publishes
    `weights()` as "model" (what an afterstate critic imagines with), and the policy learner
    mixes `sample(rows)` into each batch (AlgoConfig.real_rows of its rows are real)."""

    updates: int  # gradient steps over all fits
    fits: int
    trained_at: int  # env step of the newest fit (on Ray: the replay's transitions then); -1: never fitted

    def next_fit_at(self, min_size: int) -> int: ...
    def fit_and_rollout(self, replay: dict, env_step: int) -> dict[str, float]: ...
    def sample(self, rows: int) -> "Batch | None": ...
    def weights(self) -> dict: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


# (config, obs_dim, act_dim, task spec, the actor it rolls out with, device) -> its data model
DataModelFactory = Callable[[AlgoConfig, int, int, Any, "nn.Module", str], DataModel]


@dataclass(frozen=True)
class AlgorithmSpec:
    """One algorithm, as the registry knows it.

    name: the `algo` key's value ("as-sac").
    family: the algorithm class a report compares it within (a report column group: "sac" for
        sac, as-sac and the SAC variants).
    summary: one line for `--help`.
    keys: the algorithm keys it reads beyond COMMON_KEYS.
    rule: the actor-critic rule of its policy learner; None for the candidate scorers (DQN).
    stochastic_actor: π(·|s) sampled (SAC) rather than μ(s) plus noise.
    afterstate: an afterstate critic V(s, f_trans(s, a)) instead of Q(s, a).
    discrete: chooses among a task's candidate actions (DQN family) instead of an actor's output.
    data_model: builds its DataModel (a model refitted on the whole replay that supplies imagined
        transitions: MBPO's Gaussian ensemble, branched rollouts and model buffer), or None.
    variants: variant name → the keys it sets (besides algo); the bare name is added as itself.
    label: the report's label of a run from its settings (`Settings`) and its task id.
    check: algorithm-specific consistency checks of a config; raise ValueError naming the value.
    options: keys of its own, name → default (bool, int, float or str; the default's type is the
        key's). They are flat config keys like any other for this algorithm (`--set name=value`,
        presets, config.yaml), unknown to every other; `AlgoConfig.option(name)` reads them.
    """

    name: str
    family: str
    summary: str
    keys: tuple[str, ...]
    label: Callable[["AlgorithmSpec", Settings, str], str]
    rule: RuleFactory | None = None
    stochastic_actor: bool = False
    afterstate: bool = False
    discrete: bool = False
    data_model: DataModelFactory | None = None
    variants: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    check: Callable[[AlgoConfig], None] | None = None
    options: Mapping[str, bool | int | float | str] = field(default_factory=dict)

    def reads(self, key: str) -> bool:
        return key in COMMON_KEYS or key in self.keys or key in self.options

    def variant_table(self) -> dict[str, dict[str, Any]]:
        """Every name this algorithm answers to → its config keys, the bare name first."""
        return {self.name: {"algo": self.name}, **{n: {"algo": self.name, **keys} for n, keys in self.variants.items()}}


def plain_label(spec: AlgorithmSpec, settings: Settings, env: str) -> str:
    """A baseline's label: its name in capitals (SAC, TD3, MBPO)."""
    return spec.name.upper()


def afterstate_label(spec: AlgorithmSpec, settings: Settings, env: str) -> str:
    """AS-SAC, AS-SAC-AR, AS-SAC-SingleInput, AS-SAC-Latent-AR, AS-SAC-GT, ...: the name in
    capitals, then one suffix per setting that departs from the paper's base form."""
    suffixes = []
    critic_input = settings("critic_input")
    if critic_input != "state-afterstate":
        suffixes.append({"afterstate": "SingleInput", "state-latent": "Latent", "latent": "LatentOnly"}.get(critic_input, str(critic_input)))
    if settings("reward_in_actor"):
        suffixes.append("AR")
    if settings("models") == "ground-truth":
        suffixes.append("GT")
    else:
        if settings("reward_model") == "learned":  # PaintGym's learned f_rew (D.3); exact, from the predicted canvas, by default
            suffixes.append("RewardNet")
        if env == PAINT_ENV_ID and settings("model_objective") == "elbo":  # PaintGym's cVAE trained on the ELBO alone
            suffixes.append("ELBO")
        if settings("model_maps") == "mlp":  # PaintGym's cVAE as the paper's D.3 lists it, an MLP decoder to every pixel
            suffixes.append("D3Decoder")
    if settings("dynamics_target") == "next_state":  # the paper's D.2 form of the MLP world model
        suffixes.append("NextState")
    if settings("imagined_termination") in ("value", "learned"):  # V alone, or the world model's classifier, at imagined ends
        suffixes.append({"value": "ValueTerm", "learned": "LearnedTerm"}[settings("imagined_termination")])
    return "-".join([spec.name.upper(), *suffixes])
