"""FlatAdam equals torch.optim.Adam step for step; flat parameters alias their modules; clipping."""

from __future__ import annotations

import pytest
import torch

from tdec_policy.core.nets import EnsembleMLP
from tdec_policy.core.optim import FlatAdam, clip_grad_norm_, flatten_into, grad_views


@pytest.mark.parametrize("lr", [1e-3, 1e-2])
def test_flat_adam_equals_torch_adam_over_several_steps(lr: float) -> None:
    torch.manual_seed(0)
    net = EnsembleMLP(3, 5, 2, (7, 7))
    reference = EnsembleMLP(3, 5, 2, (7, 7))
    reference.load_state_dict(net.state_dict())
    params = list(net.parameters())
    flat = flatten_into(params)
    opt = FlatAdam(flat, lr)
    torch_opt = torch.optim.Adam(reference.parameters(), lr=lr)
    grad = torch.zeros_like(flat)
    views = grad_views(grad, params)
    for step in range(1, 8):
        # Gradients of a real loss, of mixed scales (some exactly zero through dead ReLUs), and
        # a changing sign so that both moments are exercised.
        x = torch.randn(3, 16, 5)
        target = torch.randn(3, 16, 2) * step
        for model in (net, reference):
            model.zero_grad()
            ((model(x) - target).square().mean() * (-1) ** step).backward()
        for v, p in zip(views, params, strict=True):
            v.copy_(p.grad)
        opt.step(grad)
        torch_opt.step()
        torch.testing.assert_close(flat, torch.cat([p.detach().reshape(-1) for p in reference.parameters()]),
                                   rtol=1e-6, atol=1e-7)
    states = [torch_opt.state[p] for p in reference.parameters()]
    torch.testing.assert_close(opt.exp_avg, torch.cat([s["exp_avg"].reshape(-1) for s in states]),
                               rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(opt.exp_avg_sq, torch.cat([s["exp_avg_sq"].reshape(-1) for s in states]),
                               rtol=1e-6, atol=1e-10)
    assert opt.steps == 7 and all(int(s["step"]) == 7 for s in states)


def test_flat_adam_state_round_trips_and_continues_identically() -> None:
    torch.manual_seed(1)
    a, b = torch.randn(20), torch.zeros(20)
    opt_a, opt_b = FlatAdam(a, 1e-2), FlatAdam(b, 1e-2)
    for _ in range(3):
        opt_a.step(torch.randn(20))
    b.copy_(a)
    opt_b.load_state_dict(opt_a.state_dict())
    g = torch.randn(20)
    opt_a.step(g)
    opt_b.step(g)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match="shape"):
        FlatAdam(torch.zeros(3), 1e-3).load_state_dict(opt_a.state_dict())


def test_flattened_parameters_alias_the_flat_tensor() -> None:
    net = EnsembleMLP(2, 3, 1, (4,))
    flat = flatten_into(net.parameters())
    flat.fill_(0.5)
    assert all(torch.all(p == 0.5) for p in net.parameters())
    assert flat.numel() == sum(p.numel() for p in net.parameters())


def test_clip_grad_norm_scales_only_above_the_limit_and_counts_several_tensors_jointly() -> None:
    g = torch.tensor([3.0, 4.0])
    clip_grad_norm_(g, 10.0)
    torch.testing.assert_close(g, torch.tensor([3.0, 4.0]))
    clip_grad_norm_(g, 1.0)
    torch.testing.assert_close(g, torch.tensor([0.6, 0.8]))
    parts = [torch.tensor([3.0]), torch.tensor([4.0])]
    clip_grad_norm_(parts, 2.5)
    torch.testing.assert_close(torch.cat(parts), torch.tensor([1.5, 2.0]))
    off = torch.tensor([300.0, 400.0])
    clip_grad_norm_(off, 0.0)
    torch.testing.assert_close(off, torch.tensor([300.0, 400.0]))
