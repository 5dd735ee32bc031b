"""Memory before any work: what a run's replay and data set will take (the task kind's
`memory_estimate`) against what the machine can still give (`available_memory`), checked before
anything is allocated so that a run too big for the machine fails in one line, not in numpy."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from afterstate_rl.run.config import ConfigError


def available_memory() -> int | None:
    """Bytes a new allocation can still get now: Linux's MemAvailable (/proc/meminfo: free memory
    plus the page cache and whatever else the kernel can reclaim), else free pages only
    (SC_AVPHYS_PAGES · SC_PAGE_SIZE, which errs low: the page cache is left out), capped by the
    process's cgroup v2 limit (a container's: memory.max − memory.current + its inactive page
    cache, which the kernel reclaims first); None if none is known."""
    available = None
    try:
        with open("/proc/meminfo") as f:
            available = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration, ValueError, IndexError):
        try:
            available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            pass
    try:
        group = next(line.strip()[3:] for line in Path("/proc/self/cgroup").read_text().splitlines() if line.startswith("0::"))
        folder = Path("/sys/fs/cgroup") / group.lstrip("/")
        limit = (folder / "memory.max").read_text().strip()
        if limit != "max":
            stat = dict(line.split() for line in (folder / "memory.stat").read_text().splitlines() if line.count(" ") == 1)
            used = int((folder / "memory.current").read_text()) - int(stat.get("inactive_file", 0))
            left = max(int(limit) - used, 0)
            available = left if available is None else min(available, left)
    except (OSError, StopIteration, ValueError):
        pass
    return available


def _size(n: int) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.2f} {unit}"
    return f"{n} B"


def check_memory(kind: Any, buffer_size: int, max_lanes: int, dataset_copies: int = 1) -> dict | None:
    """For a kind that estimates its memory (`memory_estimate`: every kind here), raise ConfigError
    if the replay and the data set exceed the memory available now (available_memory),
    before any of it is allocated; the image tasks also print one line of what they take."""
    estimate = getattr(kind, "memory_estimate", None)
    if estimate is None:
        return None
    e, available = estimate(buffer_size, max_lanes, dataset_copies), available_memory()
    data = (f"data set {_size(e['dataset_bytes'])} memory-mapped from the image cache (page cache, counted as 0 B of RAM)"
            if e["dataset_mapped"] else f"data set {_size(e['dataset_ram_bytes'])} in RAM")
    if e["dataset_bytes"]:  # the image tasks, whose replay and data set are what a machine's RAM bounds
        print(f"afterstate: memory: replay {_size(e['replay_bytes'])} (buffer_size={buffer_size}) + {data} = "
              f"{_size(e['ram_bytes'])} of {'an unknown amount' if available is None else _size(available)} available")
    if available is not None and e["ram_bytes"] > available:
        budget = available - e["dataset_ram_bytes"] - e["replay_fixed_bytes"]
        fits = max(int(budget / e["replay_bytes_per_transition"]) - 1, 0)
        raise ConfigError(f"the run needs {_size(e['ram_bytes'])} ({e['ram_bytes']} B) of RAM: the replay {_size(e['replay_bytes'])} "
                          f"for buffer_size={buffer_size} + the data set {_size(e['dataset_ram_bytes'])} in RAM, but "
                          f"{_size(available)} ({available} B) is available; lower buffer_size (at most {fits} fit"
                          + (")" if e["dataset_mapped"] or not e["dataset_bytes"] else " with this data set) or dataset_limit (fewer images in RAM)"))
    return e
