"""Run storage: a run folder at a URI of any store pyarrow.fs reaches (s3://, gs://, file://) or a
plain path.

A run always trains in a local folder: the runtimes, the replay actor's write-ahead log and the
TensorBoard writer write files there as they do for a plain path. For a store URI that folder is
the run's local copy, `<staging root>/<scheme>/<bucket>/<prefix>` (the root is
`$AFTERSTATE_STAGING`, else `~/.cache/afterstate-rl/runs`), and `RunStore.push` mirrors it to the
store: at the start (config.yaml, and the Ray runtime's step-0 checkpoint), after every
checkpoint, and at the end of the run, with every file that changed since the last push (the new
checkpoint with its replay snapshot, metrics, events, evaluations, TensorBoard events, the
learners' newest states and the write-ahead log's segments), and with the checkpoints and log
segments the folder pruned removed from the store too. A machine lost mid-run therefore loses
at most what was written after the newest checkpoint; the store keeps a whole run up to it.

`--resume <uri>` pulls the run into the local copy first (on any machine: only the store is
needed), unless the local copy of this machine is at a newer checkpoint than the store (a run
whose store went away mid-run), which is then used and pushed.

Credentials and endpoint come from the environment, as pyarrow and the clouds read them (the
AWS_* variables, AWS_ENDPOINT_URL included, for any S3-compatible store; GOOGLE_APPLICATION_CREDENTIALS
for GCS); nothing of them is written to the run folder. A store that fails is retried
STORE_TRIES times, then reported as StorageError naming the URI and what went wrong.
"""

from __future__ import annotations

import os
import time
import urllib.parse
from pathlib import Path
from collections.abc import Iterable
from typing import Any, Callable, TypeVar

import pyarrow.fs as pafs

STAGING_ENV = "AFTERSTATE_STAGING"
STORE_TRIES = 3
RETRY_S = 0.5  # before the first retry; doubled after each
SKIPPED = (".lock",)  # this machine's own: the driver's lock
_MIRRORED = ("checkpoints", "replay_log", "learner_state")  # folders whose pruned files are pruned in the store too
T = TypeVar("T")


class StorageError(OSError):
    """A run store that cannot be used: no bucket, no permission, unreachable, not a store."""


def is_store_uri(location: str | os.PathLike) -> bool:
    """True for a URI with a scheme of a store (s3://, gs://, ...); False for a plain path or file://."""
    scheme = urllib.parse.urlsplit(str(location)).scheme
    return len(scheme) > 1 and scheme != "file"  # one letter: a Windows drive


def local_path(location: str | os.PathLike) -> Path:
    """A plain path or a file:// URI as a Path."""
    text = str(location)
    if text.startswith("file://"):
        return Path(urllib.parse.unquote(urllib.parse.urlsplit(text).path))
    return Path(text)


def staging_root() -> Path:
    return Path(os.environ.get(STAGING_ENV) or Path.home() / ".cache" / "afterstate-rl" / "runs")


def _kind(exc: BaseException) -> str:
    """What a store error means, in a few words."""
    lowered = str(exc).lower()
    if "no_such_bucket" in lowered or "nosuchbucket" in lowered or "bucket does not exist" in lowered:
        return "the bucket does not exist"
    if "access_denied" in lowered or "accessdenied" in lowered or "forbidden" in lowered or "403" in lowered:
        return "no permission (check the credentials in the environment)"
    if any(s in lowered for s in ("connect", "timed out", "timeout", "network", "curl", "unreachable", "resolve host")):
        return "the store is unreachable"
    return "the store refused"


PERMANENT = ("the bucket does not exist", "no permission (check the credentials in the environment)")  # not retried


def _why(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{_kind(exc)}: {text.splitlines()[0] if text else type(exc).__name__}"


def _filesystem(uri: str) -> tuple[pafs.FileSystem, str]:
    fs, root = pafs.FileSystem.from_uri(uri)
    if isinstance(fs, pafs.S3FileSystem):  # the endpoint of any S3-compatible store, bounded timeouts and retries
        fs = pafs.S3FileSystem(region=fs.region, endpoint_override=os.environ.get("AWS_ENDPOINT_URL") or None,
                               connect_timeout=5, request_timeout=30,
                               retry_strategy=pafs.AwsStandardS3RetryStrategy(max_attempts=3))
    return fs, root.rstrip("/")


class RunStore:
    """A run folder's copy in a store, mirrored from its local copy `local`."""

    def __init__(self, uri: str, local: Path | None = None, tries: int = STORE_TRIES) -> None:
        self.uri, self.tries = uri.rstrip("/"), tries
        parts = urllib.parse.urlsplit(self.uri)
        self.local = local if local is not None else staging_root() / parts.scheme / parts.netloc / parts.path.strip("/")
        try:
            self.fs, self.root = _filesystem(self.uri)
        except (OSError, ValueError) as exc:
            raise StorageError(f"run store {self.uri}: {_why(exc)}") from None
        self.pushed: dict[str, tuple[int, int]] = {}  # relative path -> (size, mtime_ns) as last pushed

    def __repr__(self) -> str:
        return f"RunStore({self.uri!r}, local={str(self.local)!r})"

    # ----- retries ---------------------------------------------------------------------------
    def _retry(self, what: str, call: Callable[[], T]) -> T:
        wait = RETRY_S
        for attempt in range(self.tries):
            try:
                return call()
            except (OSError, ValueError) as exc:
                if _kind(exc) in PERMANENT:
                    raise StorageError(f"run store {self.uri}: {what} failed; {_why(exc)}") from None
                if attempt == self.tries - 1:
                    raise StorageError(f"run store {self.uri}: {what} failed {self.tries} times; {_why(exc)}") from None
                time.sleep(wait)
                wait *= 2
        raise AssertionError("unreachable")

    # ----- reading -----------------------------------------------------------------------------
    def remote_files(self) -> dict[str, int]:
        """Relative path -> size of every file of the run in the store."""
        def listing() -> dict[str, int]:
            infos = self.fs.get_file_info(pafs.FileSelector(self.root, recursive=True, allow_not_found=True))
            return {info.path[len(self.root) + 1:]: info.size for info in infos if info.type == pafs.FileType.File}
        return self._retry("listing the run", listing)

    def check(self, must_hold_run: bool | None) -> None:
        """StorageError unless the store answers and takes writes here; with `must_hold_run` True
        the store must hold a run (config.yaml), with False it must not."""
        probe = f"{self.root}/.afterstate-write-check"

        def write_and_remove() -> None:
            with self.fs.open_output_stream(probe) as out:
                out.write(b"ok")
            self.fs.delete_file(probe)
        self._retry("writing to it", write_and_remove)  # first: the bucket, the permission and the endpoint
        files = self.remote_files()
        if must_hold_run is False and "config.yaml" in files:
            raise StorageError(f"run store {self.uri} already holds a run; continue it with --resume {self.uri} or choose another --run-dir")
        if must_hold_run and "config.yaml" not in files and not (self.local / "config.yaml").is_file():
            raise StorageError(f"run store {self.uri} holds no run (no config.yaml there)")

    def clear(self) -> None:
        """Remove every file of the run from the store (a run killed before its first checkpoint:
        nothing there can be resumed, and it starts again)."""
        for name in self.remote_files():
            self._retry(f"removing {name}", lambda name=name: self.fs.delete_file(f"{self.root}/{name}"))
        self.pushed.clear()

    @staticmethod
    def newest_step(names: Any) -> int:
        """The newest whole checkpoint's env step among run-relative file names (-1: none)."""
        steps = [int(p.split("/")[1].removeprefix("step_")) for p in names
                 if p.startswith("checkpoints/step_") and p.endswith("/state.pt")]
        return max(steps, default=-1)

    def pull(self) -> Path:
        """Bring the run into the local copy (files the store has that it lacks, or differ in size),
        unless the local copy is at a newer checkpoint; returns the local copy."""
        remote = self.remote_files()
        local_files = {str(p.relative_to(self.local)): p.stat().st_size for p in self.local.rglob("*") if p.is_file()} \
            if self.local.is_dir() else {}
        if local_files and self.newest_step(local_files) > self.newest_step(remote):
            print(f"afterstate: note: the local copy {self.local} is at a newer checkpoint than {self.uri}; continuing from it "
                  "(it is pushed to the store from now on)")
            return self.local
        self.fetch(name for name, size in remote.items() if local_files.get(name) != size)
        for name in local_files.keys() - remote.keys():  # what the store's run does not hold (an older local copy's files)
            if name.split("/")[0] in _MIRRORED:
                (self.local / name).unlink()
        for name in remote:
            path = self.local / name
            self.pushed[name] = (path.stat().st_size, path.stat().st_mtime_ns)
        return self.local

    def fetch(self, names: Iterable[str]) -> Path:
        """Download `names` (paths relative to the store's run, as `remote_files` lists them) into
        the local copy, each whole or not at all; returns the local copy."""
        for name in names:
            target = self.local / name
            target.parent.mkdir(parents=True, exist_ok=True)
            self._retry(f"reading {name}", lambda name=name, target=target: self._download(name, target))
        return self.local

    def _download(self, name: str, target: Path) -> None:
        tmp = target.with_name(target.name + ".part")
        with self.fs.open_input_stream(f"{self.root}/{name}") as src, open(tmp, "wb") as dst:
            while block := src.read(1 << 22):
                dst.write(block)
        os.replace(tmp, target)

    # ----- writing -----------------------------------------------------------------------------
    def push(self) -> int:
        """Mirror the local copy to the store: every file changed since the last push, then the
        removal of pruned checkpoints and log segments. Returns the files uploaded."""
        current: dict[str, tuple[int, int]] = {}
        for path in self.local.rglob("*"):
            name = str(path.relative_to(self.local))
            if path.is_file() and path.name not in SKIPPED and not any(part.startswith(".tmp") or part.endswith((".tmp", ".part"))
                                                                         for part in name.split("/")):
                stat = path.stat()
                current[name] = (stat.st_size, stat.st_mtime_ns)
        changed = sorted((n for n, s in current.items() if self.pushed.get(n) != s), key=lambda n: n.endswith("state.pt"))
        for name in changed:  # a checkpoint's state.pt last: a store copy with it is whole
            self._retry(f"writing {name}", lambda name=name: self._upload(name))
            self.pushed[name] = current[name]
        gone = [n for n in self.pushed if n not in current and n.split("/")[0] in _MIRRORED]
        for name in gone:
            self._retry(f"removing {name}", lambda name=name: self.fs.delete_file(f"{self.root}/{name}"))
            del self.pushed[name]
        return len(changed)

    def _upload(self, name: str) -> None:
        with open(self.local / name, "rb") as src, self.fs.open_output_stream(f"{self.root}/{name}") as dst:
            while block := src.read(1 << 22):
                dst.write(block)


def run_location(location: str | os.PathLike, resume: bool) -> tuple[Path, RunStore | None]:
    """(the local folder a run trains in, its RunStore or None) for a path or a store URI; for a
    resume from a store, the run is pulled into the local folder first."""
    if not is_store_uri(location):
        return local_path(location), None
    store = RunStore(str(location))
    store.check(must_hold_run=resume)
    if resume:
        store.pull()
    return store.local, store
