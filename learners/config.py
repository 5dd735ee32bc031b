"""The algorithm's configuration: which update rule, which afterstate variant, its hyper-parameters."""

from __future__ import annotations

from dataclasses import dataclass

from afterstate_rl.learners.algorithms import AlgorithmSpec, algorithm_spec, readers

CRITIC_INPUTS = ("state-afterstate", "afterstate", "state-latent", "latent")
MODELS = ("learned", "ground-truth")
IMAGINED_TERMINATIONS = ("known", "learned", "value")
ENCODERS = ("small", "resnet18")  # conv encoders for image observations (conv_networks)
MODEL_MAPS = ("stroke", "full")  # PaintWorldModel decoders (learners/paint_model.py)
MODEL_OBJECTIVES = ("hybrid", "elbo")  # PaintWorldModel losses: Sohn et al.'s hybrid, or the ELBO alone
FP32_PRECISIONS = ("ieee", "bf16", "autocast-bf16")  # torch's names (torch.backends.mkldnn.matmul.fp32_precision), and autocast
REWARD_MODELS = ("exact", "learned")  # PaintWorldModel f_rew: the task's reward of the predicted canvas, or a learned net
DYNAMICS_TARGETS = ("delta", "next_state")  # learners.world_model.WorldModel's (kept equal there)


def cpu_has_bf16() -> bool:
    """Whether oneDNN can compute bfloat16 matmuls on this CPU (AMX or AVX512-BF16): fp32_precision bf16 needs it."""
    import torch

    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not one of {', '.join(allowed)}")


@dataclass(frozen=True)
class AlgoConfig:
    """Hyper-parameters of one agent. Defaults follow the paper's Table 4 (Pendulum / MuJoCo).

    action_penalty keeps a deterministic actor off the tanh bounds, where its gradient vanishes:
      on PaintGym an actor whose opacity saturates at 0 paints nothing, gets no colour or position
      gradient, and stays there (BENCHMARKS.md). 0 (off) elsewhere.

    Afterstate variants (only meaningful for the `as-*` algorithms):
      critic_input: "state-afterstate" V(s, s₁) (default); "afterstate" V(s₁) (SingleInput);
          "state-latent" V(s, z) with z = enc_trans(s, a), the dynamics encoder's 32-d latent (Latent);
          "latent" V(z) alone (RecSim's AS-DQN-Latent, appendix C.2).
      reward_in_actor: the AR flag (variant names `-ar`). Off by default, the paper's base
          variant ("Ours" in Table 2); on, the actor ascends exactly the
          Q(s, a) = f_rew(s, a) + γ·V(s, f_trans(s, a)) that Eq. 3 writes and whose next-step value
          the critic target (Eq. 2) already contains.
      models: "learned" (dynamics and reward trained on replay) or "ground-truth" (GT; needs a task
          with exact models, e.g. Pendulum-v1).
      imagined_termination: "known" masks V' at imagined next states that the task's known
          termination function calls terminal; "learned" masks where the world model's
          termination classifier P(d | s₁), trained on the replayed flags, says terminal (the
          default on an env without a known function); "value" trusts V, whose (1 − d₁) targets
          teach it that terminal afterstates are worth zero.

    MBPO (mbpo; mbpo-as adds AS-SAC's afterstate critic and reads critic_input, reward_in_actor and
    imagined_termination; learners.mbpo): ensemble_size Gaussian networks of 4 × ensemble_hidden,
    refitted every model_train_every env steps (at most model_max_epochs epochs, None: early
    stopping only), the `elites` best on held-out MSE rolling out rollout_batch_size real start
    states for k steps, k by rollout_schedule (min_epoch, max_epoch, min_k, max_k; None: the task's
    from the original MBPO) over epochs of epoch_length env steps; the model buffer keeps
    model_retain_epochs epochs of rollouts; policy batches are real_ratio real. Their SAC is
    sac's (init_alpha, alpha_lr, target_entropy, hidden_sizes, actor_lr, critic_lr); model_lr is
    the ensemble's.
    """

    algo: str = "as-sac"  # the algorithm or variant name (afterstate train --help lists them)
    gamma: float = 0.99  # discount γ
    tau: float = 0.005  # Polyak rate of the target networks
    batch_size: int = 256  # transitions per gradient update (each learner's)
    actor_lr: float = 1e-3  # Adam learning rate of the actor
    critic_lr: float = 1e-3  # Adam learning rate of the critic (Q, or the afterstate V)
    model_lr: float = 1e-3  # Adam learning rate of the learned models (f_trans, f_rew; MBPO's ensemble)
    alpha_lr: float = 1e-3  # SAC: Adam learning rate of the temperature log α
    hidden_sizes: tuple[int, ...] = (256, 256)  # the actor's and critic's hidden layer widths
    init_alpha: float = 1.0  # SAC: the temperature α at the start
    target_entropy: float | None = None  # SAC: the entropy α is tuned to; null: −act_dim
    exploration_noise: float = 0.1  # TD3/DDPG: std of Gaussian noise on normalised actions
    action_penalty: float = 0.0  # TD3/DDPG: weight λ of λ·mean(u²) on the actor's pre-tanh output u (0: off)
    target_noise: float = 0.2  # TD3: std of the target policy smoothing noise
    target_noise_clip: float = 0.5  # TD3: the smoothing noise is clipped to ± this
    policy_delay: int = 2  # TD3: critic updates per actor update (SAC and DDPG update the actor every step)
    critic_input: str = "state-afterstate"  # what V sees: state-afterstate V(s, s₁), afterstate V(s₁), state-latent V(s, z), latent V(z)
    reward_in_actor: bool = False  # AR: the actor ascends f_rew + γV (Eq. 3 as written); false: γV alone, the paper's "Ours"
    models: str = "learned"  # f_trans and f_rew: learned on replay, or ground-truth (GT: the task's exact models)
    imagined_termination: str = "known"  # at imagined next states: known (the task's termination function), learned (a classifier), value (V alone)
    model_hidden: int = 256  # hidden width of the learned world model
    model_latent: int = 32  # the dynamics encoder's latent z (Latent variants; PaintGym's cVAE latent)
    dynamics_target: str = "delta"  # the MLP world model's output: "delta" (Δs = s₁ − s) or "next_state" (s₁, the paper's D.2)
    encoder: str = "small"  # image observations only: "small" (CPU) or "resnet18" (the paper's)
    # DQN family (dqn, as-dqn): ε-greedy over the candidates, ε decaying linearly with updates
    epsilon_start: float = 1.0  # DQN family: ε at the first update
    epsilon_final: float = 0.05  # DQN family: ε after the decay
    epsilon_decay_updates: int = 5_000  # DQN family: updates over which ε decays linearly
    double_q: bool = False  # DQN family: Double DQN's bootstrap (argmax by the online network, value by the target)
    # MBPO (mbpo, mbpo-as; Janner et al. 2019, the defaults of its PyTorch port Xingyu-Lin/mbpo_pytorch)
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
    model_maps: str = "stroke"  # PaintGym's cVAE decoder: "stroke" (opacity by pixel shuffle, one colour) or the first, "full"
    model_objective: str = "hybrid"  # PaintGym's cVAE loss: "hybrid" (ELBO + the z = 0 prediction's BCE) or "elbo"
    reward_model: str = "exact"  # PaintGym's f_rew: "exact" (the task's reward of the predicted canvas) or "learned" (D.3)
    # How the policy and model learners' float32 matmuls and convolutions compute: "ieee" exactly,
    # or "bf16" (CPU only: oneDNN rounds their inputs to bfloat16 and accumulates in float32, on AMX /
    # AVX512-BF16; the CPU counterpart of a GPU's TF32). Weights, optimizer state and every other op
    # stay float32. "autocast-bf16" (CPU only, the same instructions): torch.autocast, whose matmul
    # and convolution outputs and the activations between them are bfloat16 (learners.optim).
    # MBPO's ensemble fits and rollouts and the DQN family compute in ieee.
    fp32_precision: str = "ieee"  # the learners' float32 matmuls: ieee (exact), bf16 or autocast-bf16 (CPUs with AMX / AVX512-BF16)
    # Keys the algorithm's spec declares as its own (AlgorithmSpec.options), as (name, value) pairs.
    options: tuple[tuple[str, bool | int | float | str], ...] = ()

    def __post_init__(self) -> None:
        spec = self.spec  # an unknown name fails here, with the close ones
        for name, _ in self.options:
            if name not in spec.options:
                raise ValueError(f"{name!r} is not a key of algo {self.algo!r}; its own keys: {', '.join(spec.options) or 'none'}")
        _check_choice("critic_input", self.critic_input, CRITIC_INPUTS)
        _check_choice("models", self.models, MODELS)
        _check_choice("fp32_precision", self.fp32_precision, FP32_PRECISIONS)
        if self.fp32_precision != "ieee" and not cpu_has_bf16():
            raise ValueError(f"fp32_precision={self.fp32_precision!r} needs a CPU with bfloat16 matrix instructions (AMX or AVX512-BF16), "
                             "which this one lacks; use 'ieee'")
        _check_choice("imagined_termination", self.imagined_termination, IMAGINED_TERMINATIONS)
        _check_choice("dynamics_target", self.dynamics_target, DYNAMICS_TARGETS)
        _check_choice("encoder", self.encoder, ENCODERS)
        _check_choice("model_maps", self.model_maps, MODEL_MAPS)
        _check_choice("model_objective", self.model_objective, MODEL_OBJECTIVES)
        _check_choice("reward_model", self.reward_model, REWARD_MODELS)
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        for name in ("batch_size", "policy_delay", "model_hidden", "model_latent", "epsilon_decay_updates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("actor_lr", "critic_lr", "model_lr", "alpha_lr", "init_alpha"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be a non-empty list of positive ints, got {self.hidden_sizes}")
        if self.action_penalty < 0 or (self.action_penalty > 0 and not spec.reads("action_penalty")):
            raise ValueError(f"action_penalty={self.action_penalty} must be >= 0, and > 0 only for the deterministic "
                             f"actors of {', '.join(readers('action_penalty'))} (SAC's entropy term keeps its actions off the bounds); "
                             f"algo is {self.algo!r}")
        for name in ("epsilon_start", "epsilon_final"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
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
