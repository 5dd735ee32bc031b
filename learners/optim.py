"""Optimiser and target-network helpers shared by the learners."""

from __future__ import annotations

import contextlib
from typing import Iterator

import torch
from torch import nn


def configure_torch(threads: int = 1) -> None:
    """Torch settings of a process (and of each thread that runs updates): `threads` intra-op
    threads, and denormal floats flushed to zero. Adam's decaying moment estimates and ReLU
    nets' tiny gradients reach the denormal range, where x86 arithmetic is many times slower:
    a Ray SAC policy learner ran 31.7 updates/s without this and 65.3 with it (HalfCheetah)."""
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)


def adam(params, lr: float) -> torch.optim.Adam:
    # The fused kernel updates all tensors in one pass: ~10% more SAC updates/s on one CPU thread.
    return torch.optim.Adam(params, lr=lr, fused=True)


def polyak(target: nn.Module, source: nn.Module, tau: float) -> None:
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


@contextlib.contextmanager
def frozen(*modules: nn.Module | None) -> Iterator[None]:
    """No weight gradients for these modules (the actor step must not update critic or models)."""
    params = [p for m in modules if m is not None for p in m.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)
