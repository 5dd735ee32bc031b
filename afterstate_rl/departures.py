"""The departures ledger (configs/departures.yaml): every place this implementation fills in or
departs from the paper, and which of them a run has active, read from its flat config.

A departure is active in a run when its `applies` conditions match the run's config, its
`unless` ones do not, and either the paper's form is not selectable (no key, no paper value, or
a value the paper does not give) or the run's key is not at the paper's value. `afterstate report`
prints the active ones under its tables; README's table is `ledger_markdown()`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml

from afterstate_rl.run.config import ConfigError, RunConfig

LEDGER_PATH = Path(__file__).resolve().parents[1] / "configs" / "departures.yaml"


@dataclass(frozen=True)
class Departure:
    id: str
    paper: str
    here: str
    why: str
    key: str | None
    value: Any
    paper_value: Any
    measured: str
    fills_in: bool = False
    applies: dict[str, list[Any]] = field(default_factory=dict)
    unless: dict[str, list[Any]] = field(default_factory=dict)

    def active(self, values: dict[str, Any]) -> bool:
        """Whether a run of this whole flat config (`resolved`: every key, defaults filled in)
        has this departure."""
        if not all(values.get(k) in allowed for k, allowed in self.applies.items()):
            return False
        if any(values.get(k) in excluded for k, excluded in self.unless.items()):
            return False
        if self.key is None or self.fills_in or self.paper_value is None:
            return True
        return values.get(self.key) != self.paper_value


@dataclass(frozen=True)
class Ledger:
    departures: tuple[Departure, ...]
    paper_table4: dict[str, dict[str, Any]]  # task family -> Table 4's value of each key it gives

    def active(self, flat: dict[str, Any]) -> list[Departure]:
        values = resolved(flat)
        return [d for d in self.departures if d.active(values)]

    def keys(self) -> set[str]:
        return {d.key for d in self.departures if d.key is not None}


@lru_cache(maxsize=1)
def _defaults() -> dict[str, Any]:
    return RunConfig().to_flat()


def resolved(flat: dict[str, Any]) -> dict[str, Any]:
    """A run's flat config with every key: as RunConfig fills it in (defaults that depend on the
    task, such as imagined_termination, included), or, for a config this version no longer
    reads (an older run's), the plain defaults under its own keys."""
    try:
        return {**RunConfig.from_flat(flat).to_flat(), **flat}
    except Exception:  # a key or value of an older version: its own keys still say what it ran
        return {**_defaults(), **flat}


def load_ledger(path: Path = LEDGER_PATH) -> Ledger:
    """The ledger at `path`; ConfigError naming the file and the entry if it is malformed."""
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"the departures ledger {path} cannot be read: {exc}") from None
    entries = []
    for i, entry in enumerate(doc.get("departures") or []):
        try:
            entries.append(Departure(**entry))
        except TypeError as exc:
            raise ConfigError(f"{path}: departure {i} ({entry.get('id', '?') if isinstance(entry, dict) else entry!r}) is malformed: {exc}") from None
        unknown = [k for k in [*entries[-1].applies, *entries[-1].unless, *([entries[-1].key] if entries[-1].key else [])]
                   if k not in _defaults()]
        if unknown:
            raise ConfigError(f"{path}: departure {entries[-1].id} names unknown config keys {', '.join(unknown)}")
    return Ledger(tuple(entries), dict(doc.get("paper_table4") or {}))


def active_in(runs_flat: list[dict[str, Any]], ledger: Ledger) -> list[tuple[Departure, int]]:
    """The departures active in any of the runs, each with how many runs have it."""
    runs = [resolved(flat) for flat in runs_flat]
    counts = [(d, sum(d.active(values) for values in runs)) for d in ledger.departures]
    return [(d, n) for d, n in counts if n]


def departures_markdown(runs_flat: list[dict[str, Any]], ledger: Ledger) -> str:
    """The lines printed under a report's table: each active departure, in how many of its runs."""
    found = active_in(runs_flat, ledger)
    if not found:
        return "Departures from the paper in these runs: none listed in configs/departures.yaml.\n"
    lines = [f"Departures from the paper in these runs ({len(found)}, from configs/departures.yaml):", ""]
    for d, n in found:
        form = f"; the paper's form: `{d.key}: {_yaml_value(d.paper_value)}`" if d.key and d.paper_value is not None and not d.fills_in else ""
        lines.append(f"- **{d.id}** ({n} of {len(runs_flat)} runs): {d.here}. The paper: {d.paper}{form}.")
    return "\n".join(lines) + "\n"


def _yaml_value(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def ledger_markdown(ledger: Ledger) -> str:
    """README's table of the ledger."""
    lines = ["| departure | the paper | this project | key: the paper's form | measured |", "|---|---|---|---|---|"]
    for d in ledger.departures:
        if d.key is None:
            form = "not built"
        elif d.fills_in or d.paper_value is None:
            form = f"`{d.key}` (the paper gives no value)" if d.fills_in else f"`{d.key}`: not built"
        else:
            form = f"`{d.key}: {_yaml_value(d.paper_value)}`"
        lines.append(f"| {d.id} | {d.paper} | {d.here} | {form} | {d.measured} |")
    return "\n".join(lines) + "\n"
