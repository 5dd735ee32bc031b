"""TensorBoard event files beside metrics.parquet: every numeric column of a metrics row as a
scalar of the same name (tag), at step = the row's `env_step`. `tensorboard --logdir runs`
shows every run folder under runs/ as one run.

Writing is synchronous (tensorboardX's `EventsWriter`, no writer thread): a row is in the file
once `flush` returns, as the Parquet rows are. A resumed run opens a new event file whose first
event is a SessionLog START at `purge_step` = the resume step + 1, which makes TensorBoard (and
`read_scalars`) discard what the older files hold from that step on, the rows the run logged
after its checkpoint and logs again now.
"""

from __future__ import annotations

import os
import struct
import time
from numbers import Real
from pathlib import Path
from typing import Any, Mapping

from tensorboardX.event_file_writer import EventsWriter
from tensorboardX.proto.event_pb2 import Event, SessionLog
from tensorboardX.proto.summary_pb2 import Summary
from tensorboardX.record_writer import masked_crc32c

STEP_KEY = "env_step"  # the x axis of every scalar
EVENT_GLOB = "events.out.tfevents.*"


class EventFileError(RuntimeError):
    """An event file that is not a TFRecord stream of TensorBoard events."""


def scalar_values(row: Mapping[str, Any]) -> dict[str, float]:
    """The scalars of one metrics row: every real-number column but the step (None is left out)."""
    return {k: float(v) for k, v in row.items() if k != STEP_KEY and isinstance(v, Real)}


class ScalarEvents:
    """Scalar events of one run into `logdir` (the run folder). The file is opened at the first
    row, so an instance may be made before the folder exists.

    purge_step: None for a fresh run; a resumed run's resume step + 1 (see the module docstring).
    """

    def __init__(self, logdir: str | os.PathLike, purge_step: int | None = None) -> None:
        if purge_step is not None and purge_step < 0:
            raise ValueError(f"purge_step must be >= 0 or None, got {purge_step}")
        self.logdir = Path(logdir)
        self.purge_step = purge_step
        self._purge_pending = purge_step is not None
        self._writer: EventsWriter | None = None

    def _open(self, first_step: int) -> EventsWriter:
        self.logdir.mkdir(parents=True, exist_ok=True)
        # The file name holds the second it was opened; the suffix keeps two files opened in the
        # same second apart (a fresh run and its resume) and in the order they were written.
        writer = EventsWriter(str(self.logdir / "events"), f".from_{first_step:012d}.{os.getpid()}")
        if self._purge_pending:  # once per instance: a file reopened after `close` purges nothing
            writer.write_event(Event(wall_time=time.time(), step=self.purge_step, session_log=SessionLog(status=SessionLog.START)))
            self._purge_pending = False
        return writer

    def add(self, row: Mapping[str, Any]) -> None:
        """One metrics row (its `env_step` is the step) as one event holding all its scalars."""
        values = scalar_values(row)
        if not values:
            return
        if self._writer is None:
            self._writer = self._open(int(row[STEP_KEY]))
        summary = Summary(value=[Summary.Value(tag=tag, simple_value=value) for tag, value in values.items()])
        self._writer.write_event(Event(wall_time=time.time(), step=int(row[STEP_KEY]), summary=summary))

    def flush(self) -> None:
        """Rows added so far are on disk. A resumed run's purge is written even before its first
        row, so a resume stopped before logging anything leaves TensorBoard as the Parquet file."""
        if self._writer is None and self._purge_pending:
            self._writer = self._open(self.purge_step)
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        """Flush and close the file; a later `add` opens a new one."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _records(path: Path):
    """The payloads of a TFRecord file (length, masked CRC32C of the length, data, CRC of the data)."""
    data = path.read_bytes()
    offset = 0
    while offset < len(data):
        if offset + 12 > len(data):
            raise EventFileError(f"{path}: truncated record header at byte {offset}")
        header = data[offset:offset + 8]
        (length,) = struct.unpack("<Q", header)
        (header_crc,) = struct.unpack("<I", data[offset + 8:offset + 12])
        if header_crc != masked_crc32c(header):
            raise EventFileError(f"{path}: bad length checksum at byte {offset}")
        start, end = offset + 12, offset + 12 + length
        if end + 4 > len(data):
            raise EventFileError(f"{path}: truncated record at byte {offset}")
        payload = data[start:end]
        if struct.unpack("<I", data[end:end + 4])[0] != masked_crc32c(payload):
            raise EventFileError(f"{path}: bad data checksum at byte {offset}")
        yield payload
        offset = end + 4


def read_scalars(logdir: str | os.PathLike) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of the event files directly in `logdir`, as TensorBoard shows them: tag ->
    [(step, value), ...] in the order written, files read in name order, and a SessionLog START
    at step p discarding the values already read at steps >= p."""
    scalars: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(Path(logdir).glob(EVENT_GLOB)):
        for payload in _records(path):
            event = Event.FromString(payload)
            if event.HasField("session_log") and event.session_log.status == SessionLog.START:
                scalars = {tag: [(s, v) for s, v in points if s < event.step] for tag, points in scalars.items()}
            for value in event.summary.value:
                if value.HasField("simple_value"):
                    scalars.setdefault(value.tag, []).append((int(event.step), float(value.simple_value)))
    return {tag: points for tag, points in scalars.items() if points}

