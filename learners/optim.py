"""Optimiser and target-network helpers shared by the learners."""

from __future__ import annotations

import contextlib
import weakref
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


class FusedAdam(torch.optim.Adam):
    """torch.optim.Adam(fused=True) whose steps after the first call its fused kernel directly.

    Same kernel, same state and state_dict as torch's, so results are bit-identical and
    checkpoints interchangeable. What is skipped is torch's per-step bookkeeping (grouping
    tensors by device and dtype, building the state lists, the capture checks): about 0.12 ms
    of a 0.26 ms step on a SAC critic, three steps per SAC update. Any step it cannot take this
    way (the first, a parameter without a gradient, a second parameter group, AMSGrad, after
    `load_state_dict`) goes through torch's own `step`.
    """

    def __init__(self, params, lr: float) -> None:
        super().__init__(params, lr=lr, fused=True)
        self._lists: tuple[list[torch.Tensor], ...] | None = None

    def load_state_dict(self, state_dict: dict) -> None:
        super().load_state_dict(state_dict)
        self._lists = None

    @torch.no_grad()
    def step(self, closure=None):  # type: ignore[override]
        if closure is not None or len(self.param_groups) != 1 or self.param_groups[0]["amsgrad"]:
            return super().step(closure)
        if self._lists is None:
            result = super().step()  # initialises the state
            params = [p for p in self.param_groups[0]["params"] if p in self.state]
            states = [self.state[p] for p in params]
            self._lists = (params, [s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states], [s["step"] for s in states])
            return result
        params, exp_avgs, exp_avg_sqs, steps = self._lists
        grads = [p.grad for p in params]
        if any(g is None for g in grads) or len(params) != len(self.param_groups[0]["params"]):
            self._lists = None
            return super().step()
        group = self.param_groups[0]
        beta1, beta2 = group["betas"]
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=group["lr"],
                           beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"],
                           maximize=group["maximize"], grad_scale=None, found_inf=None)
        return None


def adam(params, lr: float) -> torch.optim.Adam:
    # The fused kernel updates all tensors in one pass: ~10% more SAC updates/s on one CPU thread.
    return FusedAdam(params, lr)


class _PolyakLists:
    """The tensor lists of one (target, source) pair, built once: a module's parameters and
    buffers are fixed once it trains."""

    def __init__(self, target: nn.Module, source: nn.Module) -> None:
        self.source = weakref.ref(source)
        self.params = (list(target.parameters()), list(source.parameters()))
        pairs = list(zip(target.buffers(), source.buffers()))
        floats = [(t, s) for t, s in pairs if t.is_floating_point()]
        self.float_buffers = ([t for t, _ in floats], [s for _, s in floats])
        self.other_buffers = [(t, s) for t, s in pairs if not t.is_floating_point()]


_polyak_lists: weakref.WeakKeyDictionary[nn.Module, _PolyakLists] = weakref.WeakKeyDictionary()


def polyak(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target ← (1 − τ)·target + τ·source, parameters and float buffers (BatchNorm's running
    statistics, which an eval-mode target network normalises with); integer buffers are copied."""
    lists = _polyak_lists.get(target)
    if lists is None or lists.source() is not source:
        lists = _polyak_lists[target] = _PolyakLists(target, source)
    with torch.no_grad():
        torch._foreach_lerp_(*lists.params, tau)
        if lists.float_buffers[0]:
            torch._foreach_lerp_(*lists.float_buffers, tau)
        for t, s in lists.other_buffers:
            t.copy_(s)


@contextlib.contextmanager
def fp32_precision(precision: str) -> Iterator[None]:
    """float32 matmuls and convolutions at `precision` inside (AlgoConfig.fp32_precision): "ieee"
    leaves torch as it is; "bf16" lets oneDNN round their inputs to bfloat16, accumulating in
    float32 (3-4x the sgemm rate on this machine's AMX), and restores the previous setting after;
    "autocast-bf16" runs them under torch.autocast: their outputs, and the activations between
    them, are bfloat16, while weights, gradients, optimizer state and the ops autocast keeps in
    float32 (losses, and what is computed from float32 inputs, such as PaintGym's canvases and
    rewards) stay float32."""
    if precision == "ieee":
        yield
        return
    if precision == "autocast-bf16":
        with torch.autocast("cpu", dtype=torch.bfloat16):
            yield
        return
    backends = (torch.backends.mkldnn.matmul, torch.backends.mkldnn.conv)
    before = [b.fp32_precision for b in backends]
    for b in backends:
        b.fp32_precision = precision
    try:
        yield
    finally:
        for b, value in zip(backends, before):
            b.fp32_precision = value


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
