"""Flat parameter storage and a lean Adam for many tiny updates per second.

A learner's networks are small (a few thousand weights) but updated every env step, so the
cost is per-call overhead, not arithmetic: ``torch.optim.Adam.step`` spends ~0.2 ms on
bookkeeping per call here. Instead all parameters of a learner are views into ONE contiguous
tensor (:func:`flatten_into`), Adam is seven elementwise ops on that tensor (or a slice of it
per learning rate), and a soft target update is one ``lerp_``. Gradient-norm clipping, shared
by every learner, is :func:`clip_grad_norm_`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import torch
from torch import nn


def flatten_into(params: Iterable[nn.Parameter]) -> torch.Tensor:
    """Move ``params`` into one new contiguous tensor and make each parameter a view of it.

    The parameters keep their identity (modules, state dicts and ``load_state_dict`` work as
    before); in-place updates of the returned tensor update them all at once.
    """
    params = list(params)
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    offset = 0
    for p in params:
        n = p.numel()
        p.data = flat[offset : offset + n].view_as(p)
        offset += n
    return flat


def grad_views(flat_grad: torch.Tensor, params: Iterable[nn.Parameter]) -> list[torch.Tensor]:
    """Views of ``flat_grad`` laid out like the (already flattened) ``params``."""
    views, offset = [], 0
    for p in params:
        n = p.numel()
        views.append(flat_grad[offset : offset + n].view_as(p))
        offset += n
    return views


def clip_grad_norm_(grads: torch.Tensor | Sequence[torch.Tensor], max_norm: float) -> None:
    """Scale ``grads`` in place so that their joint 2-norm is at most ``max_norm`` (``<= 0``: off).

    ``grads`` is one flat gradient tensor or several tensors whose norm counts as that of their
    concatenation. The norm is that of the whole tensor a learner passes (all its critics, or all
    its actors, at once), and a norm within the limit leaves the gradient untouched.
    """
    if max_norm <= 0:
        return
    tensors = [grads] if isinstance(grads, torch.Tensor) else list(grads)
    if len(tensors) == 1:
        norm = float(tensors[0].norm())
    else:
        norm = float(torch.linalg.vector_norm(torch.cat([g.reshape(-1) for g in tensors])))
    if norm > max_norm:
        for g in tensors:
            g.mul_(max_norm / norm)


class FlatAdam:
    """Adam (Kingma & Ba; torch's defaults betas=(0.9, 0.999), eps=1e-8) on one flat tensor."""

    def __init__(
        self, param: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        self.param = param
        self.lr = float(lr)
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.exp_avg = torch.zeros_like(param)
        self.exp_avg_sq = torch.zeros_like(param)
        self.steps = 0

    @torch.no_grad()
    def step(self, grad: torch.Tensor) -> None:
        """Apply one Adam step for gradient ``grad`` (same shape as the parameter tensor)."""
        self.steps += 1
        bc1 = 1.0 - self.beta1**self.steps
        bc2 = 1.0 - self.beta2**self.steps
        self.exp_avg.lerp_(grad, 1.0 - self.beta1)
        self.exp_avg_sq.mul_(self.beta2).addcmul_(grad, grad, value=1.0 - self.beta2)
        denom = self.exp_avg_sq.sqrt().div_(math.sqrt(bc2)).add_(self.eps)
        self.param.addcdiv_(self.exp_avg, denom, value=-self.lr / bc1)

    def state_dict(self) -> dict:
        return {"exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(), "steps": self.steps}

    @torch.no_grad()
    def load_state_dict(self, state: dict) -> None:
        if state["exp_avg"].shape != self.exp_avg.shape:
            got, want = tuple(state["exp_avg"].shape), tuple(self.exp_avg.shape)
            raise ValueError(f"optimizer state has shape {got}, expected {want}")
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.steps = int(state["steps"])


def flat_adam_state(opt: FlatAdam | torch.optim.Adam) -> dict:
    """An optimiser's state in :meth:`FlatAdam.state_dict`'s layout, for a ``torch.optim.Adam`` too.

    torch's per-parameter moments are concatenated in parameter order, so a checkpoint does not
    depend on which of the two optimisers wrote it (a learner's reference update uses torch's).
    """
    if isinstance(opt, FlatAdam):
        return opt.state_dict()
    params = [p for group in opt.param_groups for p in group["params"]]
    states = [opt.state.get(p) or {} for p in params]
    steps = {int(st["step"]) for st in states if st}
    if len(steps) > 1:
        raise ValueError(f"parameters of one optimiser took different step counts {sorted(steps)}")

    def moment(key: str) -> torch.Tensor:
        parts = [st[key].detach().reshape(-1) if st else torch.zeros(p.numel())
                 for p, st in zip(params, states, strict=True)]
        return torch.cat(parts)

    return {"exp_avg": moment("exp_avg"), "exp_avg_sq": moment("exp_avg_sq"), "steps": steps.pop() if steps else 0}


def load_flat_adam_state(opt: FlatAdam | torch.optim.Adam, state: dict) -> None:
    """Inverse of :func:`flat_adam_state`."""
    if isinstance(opt, FlatAdam):
        opt.load_state_dict(state)
        return
    params = [p for group in opt.param_groups for p in group["params"]]
    total = sum(p.numel() for p in params)
    if state["exp_avg"].shape != (total,):
        raise ValueError(f"optimizer state has shape {tuple(state['exp_avg'].shape)}, expected ({total},)")
    per_param: dict[int, dict[str, torch.Tensor]] = {}
    if int(state["steps"]) > 0:
        offset = 0
        for idx, p in enumerate(params):
            n = p.numel()
            per_param[idx] = {
                "step": torch.tensor(float(state["steps"])),
                "exp_avg": state["exp_avg"][offset : offset + n].view_as(p).clone(),
                "exp_avg_sq": state["exp_avg_sq"][offset : offset + n].view_as(p).clone(),
            }
            offset += n
    opt.load_state_dict({"state": per_param, "param_groups": opt.state_dict()["param_groups"]})
