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
    """target ← (1 − τ)·target + τ·source, parameters and float buffers (BatchNorm's running
    statistics, which an eval-mode target network normalises with); integer buffers are copied."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)
        pairs = list(zip(target.buffers(), source.buffers()))
        if pairs:
            floats = [(t, s) for t, s in pairs if t.is_floating_point()]
            if floats:
                torch._foreach_lerp_([t for t, _ in floats], [s for _, s in floats], tau)
            for t, s in pairs:
                if not t.is_floating_point():
                    t.copy_(s)


_MODE_LAYERS = (nn.modules.batchnorm._BatchNorm, nn.Dropout)


def mode_matters(module: nn.Module) -> bool:
    """Whether train/eval changes what `module` computes (cached: the scan is per module, once)."""
    found = module.__dict__.get("_mode_matters")
    if found is None:
        found = any(isinstance(m, _MODE_LAYERS) for m in module.modules())
        module.__dict__["_mode_matters"] = found
    return found


@contextlib.contextmanager
def evaluating(*modules: nn.Module | None) -> Iterator[None]:
    """These modules in eval mode (BatchNorm normalises with its running statistics, so one
    sample's output does not depend on the others in its batch), restored afterwards."""
    changed = [m for m in modules if isinstance(m, nn.Module) and m.training and mode_matters(m)]
    for m in changed:
        m.eval()
    try:
        yield
    finally:
        for m in changed:
            m.train()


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
