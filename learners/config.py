"""The algorithm's configuration: which update rule, which afterstate variant, its hyper-parameters."""

from __future__ import annotations

from dataclasses import dataclass

from afterstate_rl.learners.algorithms import COMMON_KEYS, AlgorithmSpec, algorithm_spec, readers
from afterstate_rl.learners.algorithms.afterstate import AfterstateKeys, PaintModelKeys
from afterstate_rl.learners.algorithms.ddpg import DeterministicKeys
from afterstate_rl.learners.algorithms.dqn import DQNKeys
from afterstate_rl.learners.algorithms.mbpo import MBPOKeys
from afterstate_rl.learners.algorithms.sac import SACKeys
from afterstate_rl.learners.algorithms.spec import ActorKeys, check_choice, key_names
from afterstate_rl.learners.algorithms.td3 import TD3Keys
from afterstate_rl.learners.conv_networks import ENCODERS

# Each algorithm family's keys, declared with its spec (learners/algorithms/<family>.py).
KEY_SECTIONS = (ActorKeys, SACKeys, DeterministicKeys, TD3Keys, AfterstateKeys, PaintModelKeys, DQNKeys, MBPOKeys)


def cpu_has_bf16() -> bool:
    """Whether oneDNN can compute bfloat16 matmuls on this CPU (AMX or AVX512-BF16): fp32_precision bf16 needs it."""
    import torch

    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


@dataclass(frozen=True)
class CommonKeys:
    """The keys every algorithm reads (learners.algorithms.COMMON_KEYS)."""

    algo: str = "as-sac"  # the algorithm or variant name (afterstate train --help lists them)
    gamma: float = 0.99  # discount γ
    tau: float = 0.005  # Polyak rate of the target networks
    batch_size: int = 256  # transitions per gradient update (each learner's)
    critic_lr: float = 1e-3  # Adam learning rate of the critic (Q, or the afterstate V)
    hidden_sizes: tuple[int, ...] = (256, 256)  # the actor's and critic's hidden layer widths
    encoder: str = "small"  # image observations only: "small" (CPU) or "resnet18" (the paper's)

    def check(self) -> None:
        check_choice("encoder", self.encoder, ENCODERS)
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.critic_lr <= 0:
            raise ValueError(f"critic_lr must be > 0, got {self.critic_lr}")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be a non-empty list of positive ints, got {self.hidden_sizes}")


assert key_names(CommonKeys) == COMMON_KEYS


# Python lists a dataclass's fields from its last base to its first: these bases put the common keys first.
@dataclass(frozen=True)
class AlgoConfig(*reversed((CommonKeys, *KEY_SECTIONS))):
    """Hyper-parameters of one agent. Defaults follow the paper's Table 4 (Pendulum / MuJoCo).

    Its keys are declared in key sections, each with its checks: CommonKeys (every algorithm's),
    and each family's with its spec (KEY_SECTIONS, in learners/algorithms/<family>.py: ActorKeys,
    SACKeys, DeterministicKeys, TD3Keys, AfterstateKeys, PaintModelKeys, DQNKeys, MBPOKeys).
    AlgoConfig holds them all, flat, so a learner reads config.init_alpha and `--set
    init_alpha=0.5` sets it. Which algorithms read a key is their specs' `keys`; a key set away
    from its default for an algorithm that does not read it is refused (afterstate_rl.run.config).
    """

    # Keys the algorithm's spec declares as its own (AlgorithmSpec.options), as (name, value) pairs.
    options: tuple[tuple[str, bool | int | float | str], ...] = ()

    def __post_init__(self) -> None:
        spec = self.spec  # an unknown name fails here, with the close ones
        for name, _ in self.options:
            if name not in spec.options:
                raise ValueError(f"{name!r} is not a key of algo {self.algo!r}; its own keys: {', '.join(spec.options) or 'none'}")
        for section in (CommonKeys, *KEY_SECTIONS):
            section.check(self)
        if self.fp32_precision != "ieee" and not cpu_has_bf16():
            raise ValueError(f"fp32_precision={self.fp32_precision!r} needs a CPU with bfloat16 matrix instructions (AMX or AVX512-BF16), "
                             "which this one lacks; use 'ieee'")
        if self.action_penalty > 0 and not spec.reads("action_penalty"):
            raise ValueError(f"action_penalty={self.action_penalty} must be > 0 only for the deterministic actors of "
                             f"{', '.join(readers('action_penalty'))} (SAC's entropy term keeps its actions off the bounds); "
                             f"algo is {self.algo!r}")
        if spec.check is not None:
            spec.check(self)
        if self.imagined_termination == "learned" and (self.models != "learned" or self.mbpo):
            raise ValueError("imagined_termination='learned' is a classifier the learned world model trains; "
                             f"algo={self.algo!r} with models={self.models!r} has none: use known or value")
        if self.models == "ground-truth" and self.critic_input in ("state-latent", "latent"):
            raise ValueError(f"critic_input={self.critic_input!r} needs a learned dynamics encoder; it cannot be combined with models='ground-truth'")

    def option(self, name: str) -> bool | int | float | str:
        """The value of one of the algorithm's own keys (its spec's default where not set)."""
        return dict(self.options).get(name, self.spec.options[name])

    @property
    def spec(self) -> AlgorithmSpec:
        """The registered algorithm `algo` names (learners.algorithms)."""
        return algorithm_spec(self.algo)

    @property
    def afterstate(self) -> bool:
        """An afterstate critic V(s, f_trans(s, a)): the as- algorithms and mbpo-as."""
        return self.spec.afterstate

    @property
    def mbpo(self) -> bool:
        """MBPO or MBPO + AS: a data model (a Gaussian ensemble, branched rollouts, a model buffer:
        learners.mbpo) in place of the world model."""
        return self.spec.data_model is not None

    @property
    def real_rows(self) -> int:
        """Real rows in each policy batch: all batch_size, or with a data model int(B · real_ratio)
        (the original MBPO's int(256 · 0.05) = 12), the other rows imagined."""
        return int(self.batch_size * self.real_ratio) if self.mbpo else self.batch_size

    @property
    def learned_models(self) -> bool:
        """An afterstate agent whose models a ModelLearner trains on replay batches (MBPO's
        ensemble is fitted by its own agent instead, so mbpo-as is not one)."""
        return self.afterstate and self.models == "learned" and not self.mbpo

    @property
    def has_model_learner(self) -> bool:
        """A model learner beside the policy learner (its own actor on the Ray runtime): the
        learned-model afterstate agents' ModelLearner, or MBPO's ensemble fits and rollouts."""
        return self.learned_models or self.mbpo

    @property
    def discrete(self) -> bool:
        """Acts by scoring the task's candidate actions (DQN family) instead of with an actor."""
        return self.spec.discrete
