"""The algorithm registry: every algorithm is an `AlgorithmSpec` in a module named after it
(sac, td3, ddpg, dqn, mbpo), and every name a user gives — `train --algo`, `sweep --algo`, sweep
grids, presets — resolves here, so one name means one agent everywhere.

An algorithm of one's own is a module that calls `register(spec)`. It is named on the command
line and in configs as `package.module:name` (Gymnasium's form for envs): the module is imported
first, by this process and by every process the run starts (Ray actors, sweep trials), which
then find the name registered.
"""

from __future__ import annotations

import difflib
import importlib
from typing import Any

from afterstate_rl.learners.algorithms.spec import COMMON_KEYS, AlgorithmSpec, DataModel, Learner, Rule, Settings

_BUILT_IN = ("sac", "td3", "ddpg", "dqn", "mbpo")  # the modules here, imported on the first lookup
_REGISTRY: dict[str, AlgorithmSpec] = {}
_loaded = False


class UnknownVariantError(ValueError):
    """A name that no registered algorithm or variant has."""


def register(spec: AlgorithmSpec) -> AlgorithmSpec:
    """Add `spec` under its name and its variants' names; refuses a name already taken by another spec."""
    _load_built_in()
    for name in spec.variant_table():
        owner = _owner(name)
        if owner is not None and owner is not spec:
            raise ValueError(f"algorithm or variant name {name!r} is taken by algorithm {owner.name!r}")
    _REGISTRY[spec.name] = spec
    return spec


def _owner(name: str) -> AlgorithmSpec | None:
    for spec in _REGISTRY.values():
        if name in spec.variant_table():
            return spec
    return None


def _load_built_in() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in _BUILT_IN:
        for spec in importlib.import_module(f"{__name__}.{module}").SPECS:
            _REGISTRY[spec.name] = spec


def _import_prefix(name: str) -> str:
    """`package.module:name` → name, with the module imported (it registers its algorithms)."""
    if ":" not in name:
        return name
    module, _, bare = name.rpartition(":")
    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise UnknownVariantError(f"algorithm {name!r}: module {module!r} cannot be imported ({type(exc).__name__}: {exc}); "
                                  "it must be importable in every process of the run (installed, or on PYTHONPATH)") from None
    return bare


def algorithms() -> dict[str, AlgorithmSpec]:
    """Every registered algorithm by name, in registration order (the built-ins first)."""
    _load_built_in()
    return dict(_REGISTRY)


def variant_table() -> dict[str, dict[str, Any]]:
    """Every algorithm and variant name → its config keys (`algo` and what the variant sets)."""
    return {name: keys for spec in algorithms().values() for name, keys in spec.variant_table().items()}


def _unknown(name: str, table: dict[str, Any]) -> UnknownVariantError:
    close = difflib.get_close_matches(name.lower(), list(table), n=3, cutoff=0.6)
    hint = f" (did you mean {' or '.join(close)}?)" if close else ""
    names = algorithms()
    return UnknownVariantError(f"unknown algorithm or variant {name!r}{hint}; algorithms: {', '.join(names)}; variants: "
                               f"{', '.join(v for v in table if v not in names)}")


def algorithm_spec(algo: str) -> AlgorithmSpec:
    """The spec of an `algo` value (a registered name, or `package.module:name`)."""
    bare = _import_prefix(algo)
    _load_built_in()
    if bare not in _REGISTRY:  # read in place: configs ask for their spec often
        raise _unknown(algo, {n: None for n in _REGISTRY})
    return _REGISTRY[bare]


def variant_keys(name: str, extra: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """The config keys of an algorithm or variant name (`extra`: a sweep grid's own variants,
    which come first); UnknownVariantError naming the closest names otherwise. A
    `package.module:name` keeps its prefix in `algo`, so every process of the run imports it."""
    if extra and name in extra:
        return dict(extra[name])
    prefix, _, _ = name.rpartition(":")
    bare = _import_prefix(name)
    table = variant_table()
    if bare not in table:
        raise _unknown(name, {**table, **(extra or {})})
    keys = dict(table[bare])
    if prefix:
        keys["algo"] = f"{prefix}:{keys['algo']}"
    return keys


def readers(key: str) -> list[str]:
    """The registered algorithms that read an algorithm key."""
    return [name for name, spec in algorithms().items() if spec.reads(key)]


__all__ = ["COMMON_KEYS", "AlgorithmSpec", "DataModel", "Learner", "Rule", "Settings", "UnknownVariantError", "algorithm_spec", "algorithms",
           "readers", "register", "variant_keys", "variant_table"]
