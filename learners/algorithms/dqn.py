"""DQN (Mnih et al. 2015) and AS-DQN / AS-DQN-Latent (the paper's appendix C.2) on candidate-set
tasks (RecSim): no actor, ε-greedy over the candidates' scores. The learner is
`candidate_learner.CandidateLearner`."""

from __future__ import annotations

from dataclasses import dataclass

from afterstate_rl.learners.algorithms.afterstate import AFTERSTATE_KEYS, MLP_WORLD_MODEL_KEYS, WORLD_MODEL_KEYS
from afterstate_rl.learners.algorithms.spec import AlgorithmSpec, Settings, key_names


@dataclass(frozen=True)
class DQNKeys:
    """The DQN family's exploration and bootstrap (dqn, as-dqn): ε-greedy over the candidates, ε
    decaying linearly with updates."""

    epsilon_start: float = 1.0  # DQN family: ε at the first update
    epsilon_final: float = 0.05  # DQN family: ε after the decay
    epsilon_decay_updates: int = 5_000  # DQN family: updates over which ε decays linearly
    double_q: bool = False  # DQN family: Double DQN's bootstrap (argmax by the online network, value by the target)

    def check(self) -> None:
        for name in ("epsilon_start", "epsilon_final"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.epsilon_decay_updates < 1:
            raise ValueError(f"epsilon_decay_updates must be >= 1, got {self.epsilon_decay_updates}")


DQN_KEYS = key_names(DQNKeys)


def dqn_label(spec: AlgorithmSpec, settings: Settings, env: str) -> str:
    """DQN, AS-DQN (V(f_trans(s, a))), AS-DQN-Latent (V(z)), ..., -NextState for a model that
    predicts u₁ itself (D.2's form), then -Double for Double DQN's bootstrap."""
    parts = [spec.name.upper()]
    if spec.afterstate:
        suffix = {"afterstate": None, "latent": "Latent", "state-afterstate": "StateInput", "state-latent": "StateLatent"}[settings("critic_input")]
        parts += [suffix] if suffix else []
        parts += ["NextState"] if settings("dynamics_target") == "next_state" else []
    if settings("double_q"):
        parts.append("Double")
    return "-".join(parts)


DQN = AlgorithmSpec("dqn", "dqn", "DQN over (state, candidate) pairs", DQN_KEYS, dqn_label, discrete=True)
AS_DQN = AlgorithmSpec("as-dqn", "dqn", "AS-DQN: f_rew(s, a) + γ·V(f_trans(s, a)) over the candidates (appendix C.2)",
                       (*DQN_KEYS, *AFTERSTATE_KEYS, *WORLD_MODEL_KEYS, *MLP_WORLD_MODEL_KEYS), dqn_label, afterstate=True, discrete=True,
                       variants={"as-dqn": {"critic_input": "afterstate"}, "as-dqn-latent": {"critic_input": "latent"}})
SPECS = (DQN, AS_DQN)
