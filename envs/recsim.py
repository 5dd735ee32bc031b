"""RecSim: a stochastic recommender (the paper's appendix C.1, after Ie et al. 2019's interest
evolution user and Jain et al. 2021's continuous item representations).

Each step the agent is offered K candidate items from a catalogue and recommends one (the action
is its index, Discrete(K)). The user clicks it (reward 1) or skips it (reward 0) at random, and
a click moves the user's interests at random: the task where one action does not give one next
state, so the afterstate assumption is expected to break.

Model (n item categories; defaults in `RecSimParams`):
  - user interest e_u ∈ [−1, 1]^n, drawn uniformly at each episode start; observed;
  - catalogue: M items e_i ∈ R^n from a Gaussian mixture with one centre per category, the unit
    vector of the category, spread `item_spread` (no sub-categories); drawn once from the
    catalogue seed, so training and evaluation envs of one run share it;
  - candidates: K distinct catalogue items drawn uniformly at every step (`_offer`);
  - click: score = ⟨e_u, e_i⟩, p_click = e^score / (e^score + e^score_skip);
  - on a click, with y = `interest_step` ∈ [0, 1]: Δ(e_u) = (−y|e_u| + y)·(1 − e_u) elementwise;
      e_u ← e_u + Δ with probability (e_uᵀe_i + 1)/2 (towards the item), e_u − Δ otherwise (away);
      clipped to [−1, 1]. `interest_update`: "whole" moves all of e_u, as C.1 writes it;
      "category" only the clicked item's category c (e_u,c), as RecSim's interest evolution
      masks the update by the document's topic;
  - 20 steps per episode (Table 4), ended by a time limit (`episode_end`: "truncate", the default,
      as the state holds no clock, so learners bootstrap through it; "terminate", a terminal
      step, nothing after it valued, a reading of C.1 that the paper does not rule out).

Observation (flat float32, `observation_size(n, K)` = n + K·n): [e_u (n), e_1 … e_K (K·n)], the
user then the K candidates' representations row by row; `split_observation` undoes it.

`RecSimVectorEnv` steps N users at once with numpy (no per-user Python loop) and autoresets in
the same step (`info["final_obs"]` holds the last observation of the lanes that ended);
`RecSimEnv` is one user, registered with Gymnasium as `ENV_ID`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

ENV_ID = "afterstate_rl/RecSim-v0"
EPISODE_STEPS = 20
INTEREST_UPDATES = ("whole", "category")
EPISODE_ENDS = ("truncate", "terminate")


@dataclass(frozen=True)
class RecSimParams:
    """The user and catalogue model (each key's meaning beside it)."""

    categories: int = 10  # n, the number of item categories (and the size of e_u and e_i)
    candidates: int = 10  # K, items offered per step (the action is one of them)
    catalogue_size: int = 1000  # M, items in the catalogue (K ≤ M)
    score_skip: float = 0.0  # the skip option's score; 0 makes a click on an item of zero affinity a coin flip
    interest_step: float = 0.1  # y ∈ [0, 1], how far one click moves the interest
    item_spread: float = 0.1  # standard deviation of the items around their category's centre
    interest_update: str = "whole"  # whole (C.1: a click moves every category of e_u) or category (the clicked one's, RecSim's mask)
    episode_end: str = "truncate"  # the 20th step: truncate (a time limit, bootstrapped through) or terminate (nothing after it valued)

    def __post_init__(self) -> None:
        if self.categories < 1:
            raise ValueError(f"categories (n) must be >= 1, got {self.categories}")
        if self.candidates < 1:
            raise ValueError(f"candidates (K) must be >= 1, got {self.candidates}")
        if self.candidates > self.catalogue_size:
            raise ValueError(f"candidates={self.candidates} is larger than the catalogue (catalogue_size={self.catalogue_size}): "
                             "K distinct items are offered per step, so K must be <= catalogue_size")
        if not 0.0 <= self.interest_step <= 1.0:
            raise ValueError(f"interest_step (y) must be in [0, 1], got {self.interest_step}")
        if self.item_spread < 0:
            raise ValueError(f"item_spread must be >= 0, got {self.item_spread}")
        if self.interest_update not in INTEREST_UPDATES:
            raise ValueError(f"interest_update={self.interest_update!r} is not one of {', '.join(INTEREST_UPDATES)}")
        if self.episode_end not in EPISODE_ENDS:
            raise ValueError(f"episode_end={self.episode_end!r} is not one of {', '.join(EPISODE_ENDS)}")

    @property
    def observation_size(self) -> int:
        return observation_size(self.categories, self.candidates)


# A RecSim value's part of a report label where it is not the default: "y1" for interest_step 1.0.
VALUE_LABELS = {"categories": "n", "candidates": "K", "catalogue_size": "M", "score_skip": "Skip", "interest_step": "y",
                "item_spread": "Spread"}


def setting_labels(values: dict[str, Any]) -> list[str]:
    """The parts a report adds to a RecSim run's label for settings that change the problem from
    the default one: CategoryMask (interest_update: category), Terminal (episode_end: terminate),
    and a value away from its default by its symbol (`VALUE_LABELS`: y1 for interest_step 1).
    `values`: the run's flat config (absent keys at their defaults)."""
    default = RecSimParams()
    parts = []
    if values.get("interest_update", default.interest_update) == "category":
        parts.append("CategoryMask")
    if values.get("episode_end", default.episode_end) == "terminate":
        parts.append("Terminal")
    for key, symbol in VALUE_LABELS.items():
        value = values.get(key, getattr(default, key))
        if value != getattr(default, key):
            parts.append(f"{symbol}{value:g}")
    return parts


def observation_size(categories: int, candidates: int) -> int:
    return categories + candidates * categories


def split_observation(obs: Any, candidates: int, item_dim: int) -> tuple[Any, Any]:
    """(user (..., obs − K·d), candidates (..., K, d)) of flat observations (..., obs); numpy or torch."""
    user_dim = obs.shape[-1] - candidates * item_dim
    return obs[..., :user_dim], obs[..., user_dim:].reshape(*obs.shape[:-1], candidates, item_dim)


@dataclass(frozen=True)
class Catalogue:
    """M items: representations (M, n) float32 and categories (M,) int64."""

    items: np.ndarray
    categories: np.ndarray

    @classmethod
    def sample(cls, params: RecSimParams, seed: int) -> "Catalogue":
        rng = np.random.default_rng([seed, 0x5EC])
        categories = rng.integers(params.categories, size=params.catalogue_size)
        items = np.eye(params.categories)[categories] + params.item_spread * rng.standard_normal((params.catalogue_size, params.categories))
        return cls(items.astype(np.float32), categories.astype(np.int64))


class InvalidRecommendationError(ValueError):
    """An action that is not the index of one of the K candidates."""


class RecSimVectorEnv(gym.vector.VectorEnv):
    """N users stepped at once. Actions: (N,) candidate indices in [0, K)."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, params: RecSimParams | None = None, catalogue_seed: int = 0,
                 catalogue: Catalogue | None = None) -> None:
        self.params = params = params or RecSimParams()
        self.num_envs = num_envs
        self.catalogue = catalogue if catalogue is not None else Catalogue.sample(params, catalogue_seed)
        n, k = params.categories, params.candidates
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (params.observation_size,), np.float32)
        self.single_action_space = gym.spaces.Discrete(k)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.spaces.MultiDiscrete(np.full(num_envs, k))
        self.np_random = np.random.default_rng()
        self.interest = np.zeros((num_envs, n), np.float32)
        self.offered = np.zeros((num_envs, k), np.int64)  # catalogue indices of the candidates
        self.elapsed = np.zeros(num_envs, np.int64)

    # ----- the user model --------------------------------------------------------------------
    def _new_users(self, lanes: np.ndarray) -> None:
        self.interest[lanes] = self.np_random.uniform(-1.0, 1.0, (len(lanes), self.params.categories))
        self.elapsed[lanes] = 0

    def _offer(self, lanes: np.ndarray) -> None:
        """K distinct catalogue items per lane, uniformly: K draws with replacement, redrawn for the
        lanes that drew an item twice (rare while K² ≪ M); for a dense K the K smallest of M
        uniform keys instead."""
        k, m, rng = self.params.candidates, self.params.catalogue_size, self.np_random
        if k * k > m:
            self.offered[lanes] = np.argpartition(rng.random((len(lanes), m)), k - 1, axis=1)[:, :k]
            return
        picks = rng.integers(m, size=(len(lanes), k))
        while True:
            ordered = np.sort(picks, 1)
            repeated = (ordered[:, 1:] == ordered[:, :-1]).any(1)
            if not repeated.any():
                break
            picks[repeated] = rng.integers(m, size=(int(repeated.sum()), k))
        self.offered[lanes] = picks

    def observation(self) -> np.ndarray:
        """(N, n + K·n) float32: interest, then the candidates' representations."""
        items = self.catalogue.items[self.offered].reshape(self.num_envs, -1)
        return np.concatenate([self.interest, items], axis=1)

    def _respond(self, chosen: np.ndarray) -> np.ndarray:
        """Clicks (N,) float32 on the chosen catalogue items, and the interest moved where clicked."""
        p, rng = self.params, self.np_random
        items = self.catalogue.items[chosen]
        score = np.einsum("nd,nd->n", self.interest, items)
        p_click = 1.0 / (1.0 + np.exp(p.score_skip - score))
        click = rng.random(self.num_envs) < p_click
        lanes = np.flatnonzero(click)
        towards = rng.random(len(lanes)) < np.clip((score[lanes] + 1.0) / 2.0, 0.0, 1.0)
        if p.interest_update == "whole":  # every category of each clicking user: (L, 1) × (1, n) cells
            where, towards = (lanes[:, None], np.arange(p.categories)[None, :]), towards[:, None]
        else:  # the clicked item's category: L cells
            where = (lanes, self.catalogue.categories[chosen[lanes]])
        current = self.interest[where]
        delta = (-p.interest_step * np.abs(current) + p.interest_step) * (1.0 - current)
        self.interest[where] = np.clip(current + np.where(towards, delta, -delta), -1.0, 1.0)
        return click.astype(np.float32)

    # ----- the Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        every = np.arange(self.num_envs)
        self._new_users(every)
        self._offer(every)
        return self.observation(), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        index = np.asarray(actions)
        if index.shape not in ((self.num_envs,), (self.num_envs, 1)):
            raise InvalidRecommendationError(f"actions have shape {index.shape}; expected ({self.num_envs},) candidate indices")
        index = index.reshape(self.num_envs)
        k = self.params.candidates
        if not np.issubdtype(index.dtype, np.integer):
            if not np.all(np.isfinite(index)) or not np.all(index == np.round(index)):
                bad = index[~(np.isfinite(index) & (index == np.round(index)))][0]
                raise InvalidRecommendationError(f"action {bad!r} is not a candidate index: allowed are the integers 0..{k - 1}")
            index = index.astype(np.int64)
        outside = (index < 0) | (index >= k)
        if outside.any():
            lane = int(np.flatnonzero(outside)[0])
            raise InvalidRecommendationError(f"action {int(index[lane])} of env {lane} is outside the candidate set: allowed are 0..{k - 1}")
        reward = self._respond(self.offered[np.arange(self.num_envs), index])
        self.elapsed += 1
        ended = self.elapsed >= EPISODE_STEPS
        terminated, truncated = (ended, np.zeros_like(ended)) if self.params.episode_end == "terminate" else (np.zeros_like(ended), ended)
        self._offer(np.arange(self.num_envs))
        obs = self.observation()
        info: dict[str, Any] = {}
        if ended.any():
            info["final_obs"], info["_final_obs"] = obs.copy(), ended.copy()
            lanes = np.flatnonzero(ended)
            self._new_users(lanes)
            self._offer(lanes)
            obs = self.observation()
        return obs, reward, terminated, truncated, info

    # ----- exact resume ------------------------------------------------------------------------
    def get_state(self) -> dict:
        return {"interest": self.interest.tolist(), "offered": self.offered.tolist(), "elapsed": self.elapsed.tolist(),
                "rng": self.np_random.bit_generator.state}

    def set_state(self, state: dict) -> None:
        self.interest[:] = np.asarray(state["interest"], np.float32)
        self.offered[:] = np.asarray(state["offered"], np.int64)
        self.elapsed[:] = np.asarray(state["elapsed"], np.int64)
        self.np_random.bit_generator.state = state["rng"]


class RecSimEnv(gym.Env):
    """One user (`gym.make(ENV_ID, **RecSimParams fields, catalogue_seed=...)`)."""

    metadata = {"render_modes": []}

    def __init__(self, catalogue_seed: int = 0, **params: Any) -> None:
        self._users = RecSimVectorEnv(1, RecSimParams(**params), catalogue_seed)
        self.observation_space = self._users.single_observation_space
        self.action_space = self._users.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._users.np_random = self.np_random
        obs, _ = self._users.reset()
        return obs[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self._users.step(np.asarray([action]))
        if terminated[0] or truncated[0]:  # the episode ends here: return its last observation, not the next user's
            obs = info["final_obs"]
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), {}


def register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point=RecSimEnv)


register()
