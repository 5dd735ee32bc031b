"""`afterstate report`: the paper's tables and figures from run folders alone, nothing re-run.

What a report folder holds (`write_report`):
  - table.md / table.csv: the final evaluation return, mean ± std over seeds, one row per task
    and one column per algorithm label (Tables 1-3 are this table with other columns), the best
    of each algorithm family in bold where the family has two or more columns in the row. Runs
    of one task at different budgets (the env step of the evaluation used) are never averaged
    together: each budget is a row of its own, `<task> @ <N> steps`;
  - curves/<row>.png: evaluation return against env steps, mean line and ± std band over seeds,
    every label of the table's row on its figure;
  - fig4_q_landscape.png: Q(s₀, a) on Pendulum-v1 for 200 torques evenly spaced in [−2, 2] at the
    initial state of the run's evaluation, AS-SAC beside SAC, from their final checkpoints;
  - fig6_learned_vs_gt.png: AS-SAC against AS-SAC-GT learning curves on Pendulum-v1;
  - fig7.png: on RecSim, the paper's Fig. 7: evaluation return, reward-model loss and the std of
    Q over the candidates (metrics.parquet's reward_loss and q_std) against env steps, mean ± std
    over seeds, every label of the DQN family (a label without the column is left out of its panel);
  - fig3/: the newest figure (eval/step_<N>.png) of every run whose task draws one (PaintGym's
    target / final canvas grids, the paper's Fig. 3);
  - report.md: all of the above on one page, with every note about skipped input.
Under the table (table.md and report.md): the departures from the paper active in its runs, from
the ledger configs/departures.yaml (afterstate_rl/departures.py).

Labels (`variant_label`) come from each run's config.yaml: the algorithm in capitals, and for
afterstate algorithms a suffix for each setting that differs from the paper's "Ours" (state and
afterstate input, learned models, no reward term in the actor): -SingleInput / -Latent
(critic_input), -AR (reward_in_actor), -GT (models), -RewardNet (reward_model=learned), -ELBO
(PaintGym's cVAE trained on the ELBO alone, model_objective=elbo), -ValueTerm
(imagined_termination=value). A key missing from an older config.yaml takes AlgoConfig's
default, except model_objective: a PaintGym run from before the key existed trained on the ELBO.

Standard deviations over seeds are population ones (numpy's ddof=0), as every table of
BENCHMARKS.md. Bad input is skipped with a note naming the folder, never silently: a folder with
no evaluations, an unreadable config, a second run of the same label, task and seed, a run whose
task settings differ from the others of its task (mixed tasks in one row), a checkpoint that is
not the run's own algorithm (Fig. 4).
"""

from __future__ import annotations

import csv
import dataclasses
import fnmatch
import io
import json
import re
import shutil
import tarfile
import tempfile
from collections import Counter
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Iterable, Sequence

import gymnasium as gym
import numpy as np
import torch

from afterstate_rl.departures import departures_markdown, load_ledger
from afterstate_rl.envs import TASKS, TaskConfig, paint, recsim, task_kind
from afterstate_rl.learners import AlgoConfig, algorithm_spec, build
from afterstate_rl.run.checkpoint import CheckpointError, latest_checkpoint, load_agent_state
from afterstate_rl.run.config import ConfigError
from afterstate_rl.run.folder import EVAL_SEED_OFFSET, checkpoint_meta, read_run_config, read_stored_flat
from afterstate_rl.run.storage import RunStore, is_store_uri

FAMILIES = ("sac", "td3", "ddpg", "dqn")  # table column order; other families follow, alphabetically
OURS = "AS-SAC"  # the paper's method: as-sac, state-afterstate input, learned models, no reward in the actor
FIG4_TASK, FIG4_ACTIONS, FIG4_TORQUE = "Pendulum-v1", 200, (-2.0, 2.0)
FIG7_TASK = "afterstate_rl/RecSim-v0"
FIG7_PANELS = (("eval_return", "episode return (clicks / 20 steps)"), ("reward_loss", "reward-model loss (normalised MSE)"),
               ("q_std", "std of Q over the candidates"))
_EVAL_JSON = re.compile(r"^step_(\d+)\.json$")
_EVAL_PNG = re.compile(r"^step_(\d+)\.png$")
_NOT_TASK_SETTINGS = ("env", "num_envs")  # how many envs collect does not change the task


class ReportError(ValueError):
    """Nothing to report: no run folder with evaluations among the paths given."""


# ----- labels ------------------------------------------------------------------------------
def variant_label(flat: dict[str, Any]) -> str:
    """The column label of a run from its flat config keys: "SAC", "AS-SAC", "AS-SAC-AR",
    "AS-SAC-GT", "AS-SAC-SingleInput", "AS-SAC-Latent-AR", ... (its algorithm spec's `label`), and
    on RecSim the settings that change the problem ("DQN-Terminal", `envs.recsim.setting_labels`)."""
    env, spec = str(flat.get("env", "")), algorithm_spec(str(flat["algo"]))
    # A PaintGym run from before model_objective existed trained its cVAE on the ELBO alone.
    predated = {"model_objective": "elbo"} if env == paint.ENV_ID else {}
    settings = {**dataclasses.asdict(AlgoConfig()), **predated, **flat}
    label = spec.label(spec, settings.__getitem__, env)
    if env == recsim.ENV_ID:  # a task setting that changes the problem is part of what the column ran
        label = "-".join([label, *recsim.setting_labels(flat)])
    return label


def algo_family(algo: str) -> str:
    """The algorithm class a run is compared within (its spec's family: sac for sac and as-sac,
    mbpo for mbpo and mbpo-as)."""
    return algorithm_spec(algo).family


def _label_order(label: str, family: str) -> tuple:
    rank = FAMILIES.index(family) if family in FAMILIES else len(FAMILIES)
    return rank, family, label.startswith("AS-"), label.count("-"), label


def slug(text: str) -> str:
    """A flat file name part: afterstate_rl/PaintGym-v0 -> afterstate_rl-PaintGym-v0."""
    return re.sub(r"[^A-Za-z0-9._-]", "-", text)


# ----- run folders ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Run:
    """One run folder as the report reads it.

    steps: (E,) env steps of its training evaluations (eval/step_<N>.json), increasing;
    returns: (E,) the mean evaluation return at each (undiscounted, per episode);
    budget: the env steps its final return measures (total_steps, or the last evaluation's
    step for an unfinished run); row: the table row it belongs to (its task, or its task and
    budget where the task's runs have several budgets).
    """

    path: Path
    flat: dict[str, Any]
    label: str
    family: str
    task: str
    seed: int
    steps: np.ndarray
    returns: np.ndarray
    task_settings: tuple[tuple[str, Any], ...] = field(default=())
    budget: int = 0
    row: str = ""

    @property
    def final_step(self) -> int:
        return int(self.steps[-1])

    @property
    def final_return(self) -> float:
        return float(self.returns[-1])


ARCHIVE_SUFFIXES = (".tar.gz", ".tgz", ".tar")
_unpacked: list[tempfile.TemporaryDirectory] = []  # archives read this process, removed at its exit


def _unpack(archive: Path) -> Path:
    """A .tar(.gz) of run folders (how benchmarks/results keeps finished studies: one file, not a
    file per evaluation), unpacked into a temporary folder that lives as long as this process."""
    folder = tempfile.TemporaryDirectory(prefix="afterstate-report-")
    _unpacked.append(folder)
    try:
        with tarfile.open(archive) as tar:
            tar.extractall(folder.name, filter="data")  # no absolute paths, links out or devices
    except (tarfile.TarError, OSError) as exc:
        raise ReportError(f"{archive} is not a readable archive of run folders ({type(exc).__name__}: {exc})") from None
    return Path(folder.name)


def _fetch(uri: str) -> Path:
    """The run folders at or under a store URI (s3://, gs://: run_dir's forms, credentials from
    the environment), only what a report reads (ARCHIVED), copied into a temporary folder that
    lives as long as this process."""
    folder = tempfile.TemporaryDirectory(prefix="afterstate-report-")
    _unpacked.append(folder)
    store = RunStore(uri, local=Path(folder.name) / uri.rstrip("/").rpartition("/")[2])  # a run at the URI keeps its name
    files = store.remote_files()
    runs = [name[: -len("config.yaml")] for name in files if name == "config.yaml" or name.endswith("/config.yaml")]
    wanted = [name for name in files for run in runs
              if name.startswith(run) and any(fnmatch.fnmatch(name[len(run):], pattern) for pattern in ARCHIVED)]
    return store.fetch(dict.fromkeys(wanted))


def find_run_folders(paths: Iterable[str | Path], notes: list[str]) -> list[Path]:
    """Every run folder (a folder with config.yaml) at or under `paths`, in order, each once; a
    path may also be a .tar(.gz) archive of run folders, or a store URI (s3://bucket/prefix)
    under which run folders are."""
    found: list[Path] = []
    for given in paths:
        path = _fetch(str(given)) if is_store_uri(given) else Path(given)
        if path.is_file() and path.name.endswith(ARCHIVE_SUFFIXES):
            path = _unpack(path)
        if (path / "config.yaml").is_file():
            found.append(path)
            continue
        if not path.is_dir():
            notes.append(f"{path}: no such folder, skipped")
            continue
        runs = sorted(p.parent for p in path.rglob("config.yaml"))
        runs = [r for r in runs if not any(o != r and o in r.parents for o in runs)]  # not inside another run
        if not runs:
            notes.append(f"{path} holds no run folder (no config.yaml at or under it), skipped")
        found.extend(runs)
    return list(dict.fromkeys(found))


def _task_settings(flat: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    defaults = TaskConfig()
    keys = [f.name for f in fields(TaskConfig) if f.name not in _NOT_TASK_SETTINGS]
    values = ((k, flat.get(k, getattr(defaults, k))) for k in keys)
    return tuple((k, tuple(sorted(v.items())) if isinstance(v, dict) else v) for k, v in values)  # hashable: rows compare them


def read_evaluations(run_dir: Path, notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(env steps (E,), mean returns (E,)) of eval/step_<N>.json, by step; an unreadable file is
    noted and left out."""
    points: dict[int, float] = {}
    eval_dir = run_dir / "eval"
    for path in sorted(eval_dir.iterdir()) if eval_dir.is_dir() else []:
        match = _EVAL_JSON.match(path.name)
        if not match:
            continue
        try:
            record = json.loads(path.read_text())
            points[int(record.get("env_step", match.group(1)))] = float(record["mean"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            notes.append(f"{path} is not an evaluation record ({type(exc).__name__}: {exc}), left out")
    steps = np.array(sorted(points), np.int64)
    return steps, np.array([points[s] for s in steps], float)


def load_run(run_dir: Path, notes: list[str]) -> Run | None:
    """The run of `run_dir`, or None with a note saying why it is skipped."""
    try:
        flat = read_stored_flat(run_dir)
    except ConfigError as exc:
        notes.append(f"{run_dir} skipped: {exc}")
        return None
    missing = [k for k in ("algo", "env") if k not in flat]
    if missing:
        notes.append(f"{run_dir} skipped: its config.yaml has no {' or '.join(missing)}")
        return None
    steps, returns = read_evaluations(run_dir, notes)
    if not len(steps):
        notes.append(f"{run_dir} skipped: no evaluations (no eval/step_<N>.json)")
        return None
    total = flat.get("total_steps")
    budget = int(steps[-1])
    if isinstance(total, int) and steps[-1] < total:
        notes.append(f"{run_dir} is unfinished: last evaluation at env step {steps[-1]} of total_steps={total}; that one is used")
    elif isinstance(total, int):
        budget = total
    task = str(flat["env"])
    return Run(run_dir, flat, variant_label(flat), algo_family(str(flat["algo"])), task, int(flat.get("seed", 0)),
               steps, returns, _task_settings(flat), budget)


def _keep_one_task_per_row(runs: list[Run], notes: list[str]) -> list[Run]:
    """Within each task id, the runs whose task settings are the most common ones (ties: the
    first run's); the others are skipped, each with a note naming its folder and the settings."""
    kept = []
    for task in dict.fromkeys(r.task for r in runs):
        group = [r for r in runs if r.task == task]
        counts = Counter(r.task_settings for r in group)
        best = max(counts.values())
        chosen = next(r.task_settings for r in group if counts[r.task_settings] == best)
        for r in group:
            if r.task_settings == chosen:
                kept.append(r)
                continue
            ours, theirs = dict(r.task_settings), dict(chosen)
            diff = ", ".join(f"{k}={ours[k]!r} (the others {theirs[k]!r})" for k in ours if ours[k] != theirs[k])
            notes.append(f"{r.path} skipped: mixed tasks in one row, its {task} task differs from that of the other "
                         f"{best} {task} run(s): {diff}")
    return kept


def _budget_rows(runs: list[Run], notes: list[str]) -> list[Run]:
    """Each run with its table row: its task, or `<task> @ <budget> steps` where the task's runs
    have several budgets (noted), so that no cell averages final returns of different budgets."""
    rows = []
    for task in dict.fromkeys(r.task for r in runs):
        group = [r for r in runs if r.task == task]
        budgets = sorted({r.budget for r in group})
        if len(budgets) > 1:
            notes.append(f"{task}: runs at {', '.join(f'{b:,}' for b in budgets)} env steps; one table row and one figure per "
                         "budget, none averaged across budgets")
        rows += [replace(r, row=task if len(budgets) == 1 else f"{task} @ {r.budget:,} steps") for r in group]
    return rows


def _drop_duplicate_seeds(runs: list[Run], notes: list[str]) -> list[Run]:
    kept: dict[tuple[str, str, int], Run] = {}
    for r in runs:
        key = (r.row, r.label, r.seed)
        if key in kept:
            notes.append(f"{r.path} skipped: {kept[key].path} is already the {r.label} run of {r.row} with seed {r.seed}")
        else:
            kept[key] = r
    return list(kept.values())


ARCHIVED = ("config.yaml", "metrics.parquet", "eval/step_*.json", "eval/step_*.png")  # what a report reads of a run


def write_run_archive(paths: Iterable[str | Path], archive: str | Path) -> list[str]:
    """A .tar.gz of the run folders at or under `paths` (and of archives given), each as
    `<folder name>/` holding only what a report reads (ARCHIVED): one file for a finished study
    instead of a file per evaluation. Byte-identical for the same contents (sorted, no times or
    owners). Returns the run names packed."""
    import gzip

    notes: list[str] = []
    folders = find_run_folders(paths, notes)
    if not folders:
        raise ReportError("no run folder to archive:\n  " + "\n  ".join(notes or ["no paths given"]))
    names = [f.name for f in folders]
    if len(set(names)) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise ReportError(f"run folders share a name, which an archive cannot hold twice: {', '.join(twice)}")
    archive = Path(archive)
    archive.parent.mkdir(parents=True, exist_ok=True)
    tmp = archive.with_name(archive.name + ".tmp")
    with open(tmp, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as zipped, \
            tarfile.open(fileobj=zipped, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for folder in sorted(folders, key=lambda f: f.name):
            for pattern in ARCHIVED:
                for file in sorted(folder.glob(pattern)):
                    info = tarfile.TarInfo(f"{folder.name}/{file.relative_to(folder).as_posix()}")
                    info.size, info.mode = file.stat().st_size, 0o644
                    with open(file, "rb") as f:
                        tar.addfile(info, f)
    tmp.replace(archive)
    return sorted(names)


def collect_runs(paths: Iterable[str | Path], notes: list[str]) -> list[Run]:
    """Every usable run at or under `paths`, with its table row; what is skipped is noted in `notes`."""
    runs = [r for p in find_run_folders(paths, notes) if (r := load_run(p, notes)) is not None]
    return _drop_duplicate_seeds(_budget_rows(_keep_one_task_per_row(runs, notes), notes), notes)


# ----- the table -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Cell:
    """One task × label: final evaluation returns of its runs (one per seed), their mean and
    population std, and whether it is the best of its family in the row (`best`)."""

    finals: tuple[float, ...]
    best: bool = False

    @property
    def mean(self) -> float:
        return float(np.mean(self.finals))

    @property
    def std(self) -> float:
        return float(np.std(self.finals))

    @property
    def n(self) -> int:
        return len(self.finals)


@dataclass(frozen=True)
class Table:
    tasks: tuple[str, ...]  # the rows: task ids, or `<task> @ <N> steps` where a task has several budgets
    labels: tuple[str, ...]
    families: dict[str, str]  # label -> family
    cells: dict[tuple[str, str], Cell]  # (row, label) -> cell; absent where no run


def build_table(runs: Sequence[Run], columns: Sequence[str] | None = None) -> Table:
    """The final-return table of `runs`; `columns` picks and orders the labels (default: all,
    by family — sac, td3, ddpg, dqn, others — the plain algorithm first, then AS and its variants);
    tasks in the order of the task registry (envs.TASKS)."""
    families = {r.label: r.family for r in runs}
    labels = tuple(columns) if columns is not None else tuple(sorted(families, key=lambda lb: _label_order(lb, families[lb])))
    found = {r.row: (r.task, r.budget) for r in runs if r.label in labels}
    tasks = tuple(sorted(found, key=lambda t: (list(TASKS).index(found[t][0]) if found[t][0] in TASKS else len(TASKS), found[t])))
    cells: dict[tuple[str, str], Cell] = {}
    for task in tasks:
        row = {}
        for label in labels:
            members = tuple(sorted((r for r in runs if r.row == task and r.label == label), key=lambda r: r.seed))
            if members:
                row[label] = Cell(tuple(r.final_return for r in members))
        for family in dict.fromkeys(families[lb] for lb in row):
            group = [lb for lb in row if families[lb] == family]
            if len(group) >= 2:
                top = max(row[lb].mean for lb in group)
                for lb in group:
                    if row[lb].mean == top:
                        row[lb] = Cell(row[lb].finals, best=True)
        cells.update({(task, lb): c for lb, c in row.items()})
    return Table(tasks, labels, {lb: families[lb] for lb in labels if lb in families}, cells)


def _row_format(values: Iterable[float]) -> str:
    scale = max((abs(v) for v in values), default=0.0)
    return ".0f" if scale >= 1000 else ".1f" if scale >= 10 else ".3f"


def format_cell(cell: Cell, fmt: str) -> str:
    text = f"{cell.mean:{fmt}} ± {cell.std:{fmt}}"
    return f"**{text}**" if cell.best else text


def table_markdown(table: Table) -> str:
    """The paper's format: `| task | label ... |`, cells `mean ± std`, a family's best in bold,
    `–` where a label has no run of the task; a caption line above with the seed counts."""
    counts = Counter(c.n for c in table.cells.values())
    usual = counts.most_common(1)[0][0] if counts else 0
    lines = [f"Final evaluation return, mean ± std over {usual} seeds (population std); bold: the best of each algorithm "
             f"family ({', '.join(f.upper() for f in dict.fromkeys(table.families.values()))}) in a row where it has two or more columns"
             + ("; (n=k): a cell over another number of seeds." if len(counts) > 1 else "."), "",
             "| Task | " + " | ".join(table.labels) + " |", "|---|" + "---|" * len(table.labels)]
    for task in table.tasks:
        row = [c for lb in table.labels if (c := table.cells.get((task, lb))) is not None]
        fmt = _row_format(c.mean for c in row)
        texts = []
        for label in table.labels:
            cell = table.cells.get((task, label))
            texts.append("–" if cell is None else format_cell(cell, fmt) + (f" (n={cell.n})" if cell.n != usual else ""))
        lines.append(f"| {task} | " + " | ".join(texts) + " |")
    return "\n".join(lines) + "\n"


def table_csv(table: Table) -> str:
    """One row per task: `task`, then per label `<label> mean`, `<label> std`, `<label> n`,
    `<label> best` (1 where bold); empty where a label has no run of the task."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["task", *(f"{lb} {k}" for lb in table.labels for k in ("mean", "std", "n", "best"))])
    for task in table.tasks:
        row: list[Any] = [task]
        for label in table.labels:
            cell = table.cells.get((task, label))
            row += ["", "", "", ""] if cell is None else [repr(cell.mean), repr(cell.std), cell.n, int(cell.best)]
        writer.writerow(row)
    return out.getvalue()


# ----- curves --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Curve:
    """Mean and population std over seeds at `steps` (K,): every evaluation step of any seed up
    to the end of the shortest seed, each seed's curve linearly interpolated where it has no
    evaluation of its own."""

    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n: int


def mean_band(series: Sequence[tuple[np.ndarray, np.ndarray]]) -> Curve:
    """The Curve of seeds' (steps (E,), values (E,)) series, each increasing in steps."""
    end = min(steps[-1] for steps, _ in series)
    grid = np.unique(np.concatenate([steps[steps <= end] for steps, _ in series]))
    values = np.stack([np.interp(grid, steps, v) for steps, v in series])
    return Curve(grid, values.mean(0), values.std(0), len(series))


def learning_curve(runs: Sequence[Run]) -> Curve:
    return mean_band([(r.steps, r.returns) for r in runs])


def metric_curve(runs: Sequence[Run], column: str) -> Curve | None:
    """A metrics.parquet column against env_step, over seeds; None if a run lacks it (or the file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    series = []
    for run in runs:
        try:
            rows = pq.read_table(run.path / "metrics.parquet", columns=["env_step", column]).to_pylist()
        except (OSError, pa.ArrowException, KeyError):
            return None
        points = [(r["env_step"], r[column]) for r in rows if r[column] is not None]
        if not points:
            return None
        steps, values = np.array(points, float).T
        series.append((steps, values))
    return mean_band(series)


def _figure(width: float = 6.4, height: float = 4.2, panels: int = 1):
    """A matplotlib Figure on the Agg canvas (no pyplot, no display); ReportError if matplotlib is missing."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise ReportError("afterstate report draws its figures with matplotlib, which is not installed: "
                          "pip install 'afterstate-rl[plots]' (or pip install 'matplotlib>=3.8')") from None
    figure = Figure(figsize=(width * panels, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure, [figure.add_subplot(1, panels, i + 1) for i in range(panels)]


def plot_curves(groups: dict[str, Sequence[Run]], path: Path, title: str, colors: dict[str, str] | None = None) -> dict[str, Curve]:
    """One figure: for each label its mean curve and ± std band (in `colors[label]`, a
    matplotlib colour, where given); returns the curves drawn."""
    figure, (ax,) = _figure()
    curves = {}
    for label, runs in groups.items():
        curve = curves[label] = learning_curve(runs)
        (line,) = ax.plot(curve.steps, curve.mean, label=f"{label} (n={curve.n})", color=(colors or {}).get(label), marker=_marker(curve))
        _band(ax, curve, line)
    ax.set(title=title, xlabel="env steps", ylabel="evaluation return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    return curves


def _marker(curve: Curve) -> str | None:
    """Points as markers where a curve has too few to draw a line (one evaluation: no line at all)."""
    return "o" if len(curve.steps) < 3 else None


def _band(ax: Any, curve: Curve, line: Any) -> None:
    """The ± std band; at a single step an error bar, which a band of no width cannot show."""
    if len(curve.steps) == 1:
        ax.errorbar(curve.steps, curve.mean, yerr=curve.std, color=line.get_color(), capsize=3, linewidth=1)
    else:
        ax.fill_between(curve.steps, curve.mean - curve.std, curve.mean + curve.std, color=line.get_color(), alpha=0.2, linewidth=0)


def fig7_references(groups: dict[str, Sequence[Run]]) -> dict[str, float]:
    """The greedy-affinity oracle's and the random recommender's clicks per episode, which every
    RecSim evaluation records on its own users: their mean over the runs' final evaluations."""
    found: dict[str, list[float]] = {"greedy": [], "random": []}
    for run in (r for runs in groups.values() for r in runs):
        evaluations = sorted((int(m.group(1)), p) for p in (run.path / "eval").glob("step_*.json") if (m := _EVAL_JSON.match(p.name)))
        if evaluations:
            record = json.loads(evaluations[-1][1].read_text())
            for name in found:
                if record.get(f"{name}_return") is not None:
                    found[name].append(float(record[f"{name}_return"]))
    return {name: float(np.mean(values)) for name, values in found.items() if values}


def plot_fig7(groups: dict[str, Sequence[Run]], path: Path, colors: dict[str, str]) -> None:
    """The paper's Fig. 7: return, reward-model loss and Q's spread over the candidates."""
    figure, axes = _figure(panels=len(FIG7_PANELS))
    for ax, (column, title) in zip(axes, FIG7_PANELS):
        for label, runs in groups.items():
            curve = learning_curve(runs) if column == "eval_return" else metric_curve(runs, column)
            if curve is None:
                continue  # DQN has no reward model
            (line,) = ax.plot(curve.steps, curve.mean, label=f"{label} (n={curve.n})", color=colors.get(label), marker=_marker(curve))
            _band(ax, curve, line)
        if column == "eval_return":
            for name, value in fig7_references(groups).items():
                ax.axhline(value, color="0.4", linestyle={"greedy": "--", "random": ":"}[name], linewidth=1,
                           label=f"{name} recommender ({value:.2f})")
        ax.set(title=title, xlabel="env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    figure.savefig(path, dpi=120)


def _groups(runs: Sequence[Run], row: str, labels: Sequence[str]) -> dict[str, list[Run]]:
    """The runs of one table row, by label."""
    return {lb: members for lb in labels if (members := [r for r in runs if r.row == row and r.label == lb])}


def _rows_of(runs: Sequence[Run], task: str) -> list[str]:
    """The table rows of a task, largest budget first (a paper figure is drawn from one of them)."""
    budgets = {r.row: r.budget for r in runs if r.task == task}
    return sorted(budgets, key=lambda row: -budgets[row])


# ----- Fig. 4: the Q landscape ----------------------------------------------------------------
def q_landscape(run_dir: Path, torques: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s₀ (obs_dim,), Q(s₀, a) (len(torques),)) of a run's final checkpoint: s₀ is the first
    evaluation episode's initial state (the eval env reset with the run's eval seed), `torques`
    env actions (N·m on Pendulum), mapped onto the agent's normalised [-1, 1] actions. For
    afterstate agents Q = f_rew(s₀, a) + γ(1 − d̂)·V(s₀, f_trans(s₀, a)); for plain ones the
    critic's Q(s₀, a); the minimum over twin heads in both, as a SAC actor ascends it.
    CheckpointError when the newest checkpoint is missing, damaged or another algorithm's."""
    config = read_run_config(run_dir)
    kind = task_kind(config.task, config.runtime.seed)
    seed = config.runtime.seed + EVAL_SEED_OFFSET
    env = kind.make_eval_env(1, seed)
    try:
        s0 = np.asarray(env.reset(seed=seed)[0][0], dtype=np.float32)
    finally:
        env.close()
    raw = gym.make(config.task.env).action_space  # the env's own bounds: agents act in [-1, 1] (RescaleAction)
    low, high = float(raw.low[0]), float(raw.high[0])
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    load_agent_state(agent, latest_checkpoint(run_dir, checkpoint_meta(config, kind), load_replay=None))
    learner = agent.policy_learner
    actions = torch.as_tensor(2.0 * (torques - low) / (high - low) - 1.0, dtype=torch.float32).reshape(-1, 1)
    obs = torch.as_tensor(s0).expand(len(actions), -1)
    learner.critic.eval()
    with torch.no_grad():
        if config.algo.afterstate:
            learner.model.eval()
            x1, reward, terminal = learner.value.imagine(obs, actions)
            q = reward + config.algo.gamma * (1.0 - terminal) * learner.critic(*x1).min(0).values
        else:
            q = learner.critic(obs, actions).min(0).values
    return s0, q.numpy().astype(np.float64)


def plot_q_landscape(panels: dict[str, Sequence[Run]], path: Path, notes: list[str]) -> bool:
    """Fig. 4: one panel per label, one line per seed; runs whose checkpoint does not load are
    noted and left out. False (and nothing written) when no panel has a line."""
    torques = np.linspace(*FIG4_TORQUE, FIG4_ACTIONS)
    lines: dict[str, list[tuple[Run, np.ndarray]]] = {}
    for label, runs in panels.items():
        for run in runs:
            try:
                lines.setdefault(label, []).append((run, q_landscape(run.path, torques)[1]))
            except (CheckpointError, ConfigError, ValueError) as exc:
                notes.append(f"Fig. 4: {run.path} left out: {exc}")
    lines = {lb: v for lb, v in lines.items() if v}
    if not lines:
        return False
    figure, axes = _figure(panels=len(lines))
    for ax, (label, drawn) in zip(axes, lines.items()):
        for run, q in drawn:
            ax.plot(torques, q, label=f"seed {run.seed}")
        formula = "f_rew(s₀,a) + γV(s₀, f_trans(s₀,a))" if label.startswith("AS-") else "min of twin Q(s₀,a)"
        ax.set(title=f"{label}: {formula}", xlabel="action a (torque)", ylabel="Q(s₀, a)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    figure.suptitle(f"{FIG4_TASK}: Q landscape at the initial state, final checkpoints")
    figure.savefig(path, dpi=120)
    return True


# ----- the report ----------------------------------------------------------------------------
@dataclass
class Report:
    """What `write_report` made: the table, the files written, and every note (skipped input)."""

    table: Table
    written: list[Path]
    notes: list[str]


def _first_present(candidates: Sequence[Sequence[str]], runs: Sequence[Run], task: str) -> tuple[str, tuple[str, ...]] | None:
    """(row, labels): the first candidate pair of labels with runs in one row of `task`."""
    for row in _rows_of(runs, task):
        present = {r.label for r in runs if r.row == row}
        pair = next((tuple(c) for c in candidates if set(c) <= present), None)
        if pair is not None:
            return row, pair
    return None


def write_report(paths: Iterable[str | Path], out: str | Path, columns: Sequence[str] | None = None) -> Report:
    """Read every run folder at or under `paths` and write the report folder `out` (see the
    module docstring). `columns`: the labels of the table and curves, in order (default: all).
    ReportError when no run has an evaluation, or no run matches `columns`."""
    out, notes = Path(out), []
    runs = collect_runs(paths, notes)
    if not runs:
        raise ReportError("no run folder with evaluations to report:\n  " + "\n  ".join(notes or ["no paths given"]))
    present = {r.label for r in runs}
    algo_family_of = {r.label: r.family for r in runs}
    if columns is not None:
        for label in columns:
            if label not in present:
                notes.append(f"column {label}: no run has this label (labels found: {', '.join(sorted(present))})")
        columns = [lb for lb in columns if lb in present]
        if not columns:
            raise ReportError("no run matches the columns asked for:\n  " + "\n  ".join(notes))
    table = build_table(runs, columns)
    # one colour per label in every figure
    colors = {lb: f"C{i % 10}" for i, lb in enumerate(sorted(present, key=lambda lb: _label_order(lb, algo_family_of[lb])))}
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def write(name: str, text: str) -> None:
        (out / name).write_text(text)
        written.append(out / name)

    markdown = table_markdown(table)
    try:
        markdown += "\n" + departures_markdown([r.flat for r in runs if r.label in table.labels], load_ledger())
    except ConfigError as exc:
        notes.append(f"departures not listed: {exc}")
    write("table.md", markdown)
    write("table.csv", table_csv(table))
    page = ["# Report", "", f"From {len(runs)} run folders.", "", markdown]

    page += ["## Learning curves", ""]
    for task in table.tasks:
        path = out / "curves" / f"{slug(task)}.png"
        plot_curves(_groups(runs, task, table.labels), path, task, colors)
        written.append(path)
        page += [f"![{task}](curves/{path.name})", ""]

    page += ["## Fig. 4: Q landscape on Pendulum-v1", ""]
    found = _first_present([(OURS, "SAC"), (f"{OURS}-AR", "SAC")], runs, FIG4_TASK)
    if found is None:
        notes.append(f"Fig. 4 not drawn: it needs {FIG4_TASK} runs of {OURS} (or {OURS}-AR) and SAC")
        page += [notes[-1], ""]
    elif plot_q_landscape(_groups(runs, found[0], found[1]), out / "fig4_q_landscape.png", notes):
        written.append(out / "fig4_q_landscape.png")
        page += ["![Fig. 4](fig4_q_landscape.png)", ""]
    else:
        notes.append("Fig. 4 not drawn: no checkpoint of its runs could be read")
        page += [notes[-1], ""]

    page += ["## Fig. 6: learned against ground-truth models on Pendulum-v1", ""]
    found = _first_present([(OURS, f"{OURS}-GT"), (f"{OURS}-AR", f"{OURS}-AR-GT")], runs, FIG4_TASK)
    if found is None:
        notes.append(f"Fig. 6 not drawn: it needs {FIG4_TASK} runs of {OURS} and {OURS}-GT (or {OURS}-AR and {OURS}-AR-GT)")
        page += [notes[-1], ""]
    else:
        (row, pair) = found
        plot_curves(_groups(runs, row, pair), out / "fig6_learned_vs_gt.png", f"{row}: {pair[0]} vs {pair[1]}", colors)
        written.append(out / "fig6_learned_vs_gt.png")
        page += ["![Fig. 6](fig6_learned_vs_gt.png)", ""]

    recsim_rows = _rows_of(runs, FIG7_TASK)
    recsim = _groups(runs, recsim_rows[0], table.labels) if recsim_rows else {}
    if recsim:
        page += ["## Fig. 7: the DQN family on RecSim", ""]
        plot_fig7(recsim, out / "fig7.png", colors)
        written.append(out / "fig7.png")
        page += ["![Fig. 7](fig7.png)", ""]

    figures = []
    for run in sorted(runs, key=lambda r: (r.task, _label_order(r.label, r.family), r.seed)):
        drawn = sorted((int(m.group(1)), p) for p in (run.path / "eval").glob("step_*.png") if (m := _EVAL_PNG.match(p.name)))
        if drawn:
            step, source = drawn[-1]
            target = out / "fig3" / f"{slug(run.task)}_{run.label}_s{run.seed}_step_{step}.png"
            target.parent.mkdir(exist_ok=True)
            shutil.copyfile(source, target)
            written.append(target)
            figures.append(f"![{run.label} seed {run.seed}, step {step}](fig3/{target.name})")
    if figures:
        page += ["## Fig. 3: evaluation figures (targets over final canvases)", "", *figures, ""]

    if notes:
        page += ["## Notes", "", *(f"- {n}" for n in notes), ""]
    write("report.md", "\n".join(page))
    return Report(table, written, notes)
