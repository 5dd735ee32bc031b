"""Metrics rows to Parquet: one row per logging step, the whole file rewritten atomically.

Parquet files cannot be appended to, and a run logs a few hundred rows at most, so the logger
keeps the rows in memory and rewrites the file on `flush`. On resume it starts from the rows
already on disk, dropping those logged after the checkpoint it resumes from.

Every row also goes to TensorBoard event files beside the Parquet file (afterstate_rl.run.tensorboard),
the same scalars under the same names; a resumed run's events purge the steps it logs again.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from afterstate_rl.run.tensorboard import ScalarEvents


class MetricsError(RuntimeError):
    """metrics.parquet of a run being resumed cannot be read."""


class MetricsLog:
    def __init__(self, path: str | os.PathLike, resume_step: int | None = None) -> None:
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = []
        if resume_step is not None and self.path.exists():
            try:
                table = pq.read_table(self.path)
            except (pa.ArrowException, OSError) as exc:
                aside = self.path.with_name(self.path.name + ".corrupt")
                raise MetricsError(f"{self.path} cannot be read ({type(exc).__name__}: {exc}); move it aside "
                                   f"(mv {self.path} {aside}) to resume with a new metrics log, the checkpoints are not affected") from None
            self.rows = [r for r in table.to_pylist() if r["env_step"] <= resume_step]
        self.events = ScalarEvents(self.path.parent, purge_step=None if resume_step is None else resume_step + 1)

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self.events.add(row)

    def flush(self) -> None:
        self.events.flush()
        if not self.rows:
            return
        keys = list(dict.fromkeys(k for row in self.rows for k in row))
        table = pa.Table.from_pylist([{k: row.get(k) for k in keys} for row in self.rows])
        tmp = self.path.with_name(self.path.name + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.path)

    def close(self) -> None:
        """Flush, and close the event file (a later `append` opens a new one)."""
        self.flush()
        self.events.close()
