"""Algorithm and variant names: one name, one agent, wherever it is given.

`afterstate train --algo`, `afterstate sweep --algo`, sweep grids and benchmarks resolve a name
through `variant_keys`, so a name means the same config keys everywhere, and the report's label of
the run it makes (`distributed.report.variant_label`, from those keys) is the name in capitals
with its suffixes. A bare afterstate name is the paper's base form ("Ours" in Table 2: state and
afterstate input, learned models, no reward in the actor); `-ar` adds the reward to the actor's
objective (Eq. 3 as written), `-singleinput`, `-latent` and `-gt` are Table 2's other columns.
"""

from __future__ import annotations

import difflib
from typing import Any

from afterstate_rl.learners.config import ALGOS

_PAPER_BASE = {"reward_in_actor": False}  # AlgoConfig's default too; written out so a variant says all it sets

VARIANTS: dict[str, dict[str, Any]] = {
    **{a: {"algo": a} for a in ("sac", "td3", "ddpg", "dqn")},
    **{k: v for a in ("as-sac", "as-td3", "as-ddpg") for k, v in {
        a: {"algo": a, **_PAPER_BASE},
        f"{a}-ar": {"algo": a, "reward_in_actor": True},
        f"{a}-singleinput": {"algo": a, **_PAPER_BASE, "critic_input": "afterstate"},
        f"{a}-latent": {"algo": a, **_PAPER_BASE, "critic_input": "state-latent"},
        f"{a}-gt": {"algo": a, **_PAPER_BASE, "models": "ground-truth"},
        f"{a}-ar-gt": {"algo": a, "reward_in_actor": True, "models": "ground-truth"},
    }.items()},
    "mbpo": {"algo": "mbpo"},
    "mbpo-as": {"algo": "mbpo-as", **_PAPER_BASE},
    "mbpo-as-ar": {"algo": "mbpo-as", "reward_in_actor": True},
    "as-dqn": {"algo": "as-dqn", "critic_input": "afterstate"},
    "as-dqn-latent": {"algo": "as-dqn", "critic_input": "latent"},
}
assert set(ALGOS) <= set(VARIANTS), "every algorithm is a variant name of its own"


class UnknownVariantError(ValueError):
    pass


def variant_keys(name: str, extra: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """The config keys of an algorithm or variant name (`extra`: a sweep grid's own variants, which
    come first); UnknownVariantError naming the closest names otherwise."""
    table = {**VARIANTS, **(extra or {})}
    if name in table:
        return dict(table[name])
    close = difflib.get_close_matches(name.lower(), list(table), n=3, cutoff=0.6)
    hint = f" (did you mean {' or '.join(close)}?)" if close else ""
    raise UnknownVariantError(f"unknown algorithm or variant {name!r}{hint}; algorithms: {', '.join(ALGOS)}; variants: "
                              f"{', '.join(v for v in table if v not in ALGOS)}")
