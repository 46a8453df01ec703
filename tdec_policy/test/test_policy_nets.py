"""Ensembles equal their looped per-member layers; the hand-written backward equals autograd; actor export.

The fused MADPG-TDec update against its autograd reference is in test_policy_actor_critic.py.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tdec_policy.core.nets import (
    Actor,
    EgocentricOrder,
    EnsembleLinear,
    EnsembleMLP,
    HoldTerm,
    actor_forward_numpy,
    actor_from_state_dict,
    actor_state_dict,
    backward,
    forward_cached,
    matmul_fixed_order,
    numpy_views,
    tanh_fixed_order,
)


def test_ensemble_linear_equals_looped_linear_layers() -> None:
    torch.manual_seed(0)
    layer = EnsembleLinear(5, 7, 3)
    x = torch.randn(5, 11, 7)
    out = layer(x)
    for e in range(5):
        looped = F.linear(x[e], layer.weight[e].t(), layer.bias[e, 0])
        torch.testing.assert_close(out[e], looped, rtol=0, atol=1e-6)


def test_ensemble_backward_equals_looped_backward() -> None:
    torch.manual_seed(1)
    mlp = EnsembleMLP(4, 6, 2, (8, 8))
    x = torch.randn(4, 10, 6)
    mlp(x).square().sum().backward()
    for e in range(4):
        layers = [copy.deepcopy(torch.nn.Linear(a.in_features, a.out_features)) for a in mlp.layers]
        for lin, ens in zip(layers, mlp.layers, strict=True):
            lin.weight.data.copy_(ens.weight[e].detach().t())
            lin.bias.data.copy_(ens.bias[e, 0].detach())
        h = x[e]
        for j, lin in enumerate(layers):
            h = lin(h)
            if j < len(layers) - 1:
                h = torch.relu(h)
        h.square().sum().backward()
        for lin, ens in zip(layers, mlp.layers, strict=True):
            torch.testing.assert_close(ens.weight.grad[e], lin.weight.grad.t(), rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(ens.bias.grad[e, 0], lin.bias.grad, rtol=1e-5, atol=1e-5)


def test_actor_export_matches_ensemble_member_and_round_trips() -> None:
    torch.manual_seed(2)
    ens = EnsembleMLP(3, 9, 2, (16, 16), tanh_output=True)
    obs = torch.randn(3, 5, 9)
    out = ens(obs)
    for i in range(3):
        actor = actor_from_state_dict(actor_state_dict(ens, i))
        assert isinstance(actor, Actor) and actor.obs_dim == 9 and actor.hidden_sizes == (16, 16)
        torch.testing.assert_close(actor(obs[i]), out[i], rtol=0, atol=1e-6)
    exported = actor_state_dict(ens, 1)
    with torch.no_grad():
        ens.layers[0].weight.add_(1.0)  # training continues after the export ...
    torch.testing.assert_close(actor_from_state_dict(exported)(obs[1]), out[1], rtol=0, atol=1e-6)  # ... unseen


def test_numpy_actor_forward_equals_the_torch_forward_for_an_ensemble_and_follows_updates() -> None:
    torch.manual_seed(4)
    ens = EnsembleMLP(3, 9, 2, (16, 16), tanh_output=True)
    views = numpy_views([(layer.weight, layer.bias) for layer in ens.layers])
    obs = torch.randn(3, 1, 9)
    with torch.no_grad():
        np.testing.assert_allclose(actor_forward_numpy(views, obs.numpy()), ens(obs).numpy(), rtol=1e-5, atol=1e-6)
        for p in ens.parameters():
            p.mul_(0.5)  # in-place, as the optimiser updates: the views see it
        np.testing.assert_allclose(actor_forward_numpy(views, obs.numpy()), ens(obs).numpy(), rtol=1e-5, atol=1e-6)


def test_manual_backward_equals_autograd() -> None:
    torch.manual_seed(3)
    mlp = EnsembleMLP(6, 5, 1, (12, 12))
    x = torch.randn(6, 8, 5, requires_grad=True)
    target = torch.randn(6, 8, 1)
    ((mlp(x) - target).square().mean(1).sum()).backward()
    with torch.no_grad():
        acts: list[torch.Tensor] = []
        out = forward_cached(list(mlp.layers), x.detach(), acts)
        grads = [torch.empty_like(p) for p in mlp.parameters()]
        d_in = backward(list(mlp.layers), x.detach(), acts, (out - target) * (2.0 / 8), grads, input_cols=slice(1, 4))
    for g, p in zip(grads, mlp.parameters(), strict=True):
        torch.testing.assert_close(g, p.grad, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(d_in, x.grad[:, :, 1:4], rtol=1e-5, atol=1e-6)


def test_actor_act_in_numpy_equals_the_torch_forward_also_after_new_weights_are_loaded() -> None:
    torch.manual_seed(0)
    actor, other = Actor(14, 2, (32, 32)), Actor(14, 2, (32, 32))
    obs = np.random.default_rng(0).normal(size=14).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(actor.act(obs), actor(torch.from_numpy(obs)).numpy(), rtol=1e-5, atol=1e-6)
        actor.load_state_dict(other.state_dict())  # how an agent takes a new policy version
        np.testing.assert_allclose(actor.act(obs), other(torch.from_numpy(obs)).numpy(), rtol=1e-5, atol=1e-6)
    assert actor.act(obs).shape == (2,)


def test_fixed_order_tanh_is_within_six_ulp_of_tanh_odd_and_saturates() -> None:
    x = np.linspace(-12.0, 12.0, 400_001, dtype=np.float32)
    y = tanh_fixed_order(x)
    exact = np.tanh(x.astype(np.float64))
    assert y.dtype == np.float32
    assert np.all(np.abs(y - exact) <= 6 * np.spacing(np.abs(exact).astype(np.float32)) + 1e-30)
    assert np.array_equal(tanh_fixed_order(-x), -y) and tanh_fixed_order(np.zeros(1))[0] == 0.0
    assert np.all(np.abs(y) <= 1.0)


def test_fixed_order_matmul_equals_matmul_to_rounding_for_every_layout() -> None:
    rng = np.random.default_rng(0)
    for h_shape, w_shape in [((7,), (7, 5)), ((3, 1, 9), (3, 9, 4)), ((2, 6, 64), (2, 64, 3)), ((1, 1, 1), (1, 1, 2))]:
        h, w = rng.standard_normal(h_shape).astype(np.float32), rng.standard_normal(w_shape).astype(np.float32)
        out = matmul_fixed_order(h, w)
        assert out.shape == np.matmul(h, w).shape and out.dtype == np.float32
        np.testing.assert_allclose(out, np.matmul(h.astype(np.float64), w.astype(np.float64)), rtol=1e-5, atol=1e-5)


# Weights from numpy's generator, not torch's: torch's uniform_ itself moves a bit under another ATen
# capability, so a torch-made network would differ before the forward ran.
ACT_ELSEWHERE = """
import sys, numpy as np
from tdec_policy.core.nets import actor_forward_numpy, mlp_forward_numpy
rng = np.random.default_rng(7)
sizes = [18, 64, 64, 9]
layers = [(rng.uniform(-0.3, 0.3, (3, a, b)).astype(np.float32), rng.uniform(-0.3, 0.3, (3, 1, b)).astype(np.float32))
          for a, b in zip(sizes, sizes[1:])]
obs = rng.standard_normal((3, 1, 18)).astype(np.float32)
sys.stdout.write((actor_forward_numpy(layers, obs).tobytes() + mlp_forward_numpy(layers, obs).tobytes()).hex())
"""


@pytest.mark.parametrize("kernels", [{"OPENBLAS_CORETYPE": "Prescott"}, {"OPENBLAS_CORETYPE": "Sandybridge"},
                                     {"ATEN_CPU_CAPABILITY": "default"}, {"NPY_DISABLE_CPU_FEATURES": "X86_V3"}],
                         ids=lambda k: next(iter(k.values())))
def test_acting_gives_the_same_bits_under_another_cpus_kernels(kernels: dict[str, str]) -> None:
    """The forward every acting path uses does not move a bit when BLAS, ATen or numpy's SIMD loops
    are another machine's (np.matmul and np.tanh do: the reason for the fixed order)."""
    if "NPY_DISABLE_CPU_FEATURES" in kernels and not np._core._multiarray_umath.__cpu_features__.get("AVX2"):
        pytest.skip("this CPU has no X86_V3 loops to disable")
    here = subprocess.run([sys.executable, "-c", ACT_ELSEWHERE], capture_output=True, text=True, check=True).stdout
    there = subprocess.run([sys.executable, "-c", ACT_ELSEWHERE], capture_output=True, text=True, check=True,
                           env={**os.environ, **kernels}).stdout
    assert here and here == there


def _sorted_by_hand(obs: np.ndarray, layout: list[tuple[str, int]]) -> np.ndarray:
    """The egocentric order written plainly: per row, sort (pair, length) lists with Python's stable sort."""
    start, at = 0, {}
    for name, size in layout:
        at[name] = (start, size // 2)
        start += size
    out = obs.copy()
    for row in range(len(obs)):
        t0, m = at["target_relative_positions"]
        key = [float(obs[row, t0 + 2 * k] * obs[row, t0 + 2 * k] + obs[row, t0 + 2 * k + 1] * obs[row, t0 + 2 * k + 1])
               for k in range(m)]
        order = sorted(range(m), key=lambda k: key[k])
        blocks = [at[name][0] for name in ("target_relative_positions", "target_velocities") if name in at]
        for b0 in blocks:
            out[row, b0:b0 + 2 * m] = np.concatenate([obs[row, b0 + 2 * k:b0 + 2 * k + 2] for k in order])
        p0, p = at["other_robot_relative_positions"]
        key = [float(obs[row, p0 + 2 * j] ** 2 + obs[row, p0 + 2 * j + 1] ** 2) for j in range(p)]
        order = sorted(range(p), key=lambda j: key[j])
        out[row, p0:p0 + 2 * p] = np.concatenate([obs[row, p0 + 2 * j:p0 + 2 * j + 2] for j in order])
    return out


@pytest.mark.parametrize("scenario", ["navigation", "dynamic_targets"])
def test_egocentric_order_sorts_targets_with_their_velocities_and_peers_by_distance(scenario: str) -> None:
    from tdec_sim.core.scenarios import make_env

    env = make_env(scenario)
    layout = env.observation_layout()
    obs, _ = env.reset(seed=5)
    rows = [np.stack(list(obs.values()))]
    for _ in range(5):
        obs, *_ = env.step({a: np.ones(2, np.float32) for a in env.possible_agents})
        rows.append(np.stack(list(obs.values())))
    x = np.concatenate(rows).astype(np.float32)
    x[0, 4:6] = x[0, 6:8]  # a tie between the first two targets keeps the world's order
    order = EgocentricOrder.from_layout(layout)
    np.testing.assert_array_equal(order(x), _sorted_by_hand(x, layout))
    np.testing.assert_array_equal(order(x[3]), order(x)[3])  # one observation as a row of the batch


def test_an_actor_with_an_input_order_keeps_it_through_its_state_dict() -> None:
    layout = [("own_position", 2), ("own_velocity", 2), ("target_relative_positions", 6),
              ("other_robot_relative_positions", 4)]
    order = EgocentricOrder.from_layout(layout)
    actor = Actor(14, 2, (8, 8), input_order=order)
    loaded = actor_from_state_dict({k: v.clone() for k, v in actor.state_dict().items()})
    obs = np.random.default_rng(0).normal(size=14).astype(np.float32)
    assert loaded.order is not None and loaded.order.spec == order.spec
    np.testing.assert_array_equal(loaded.act(obs), Actor.act(actor, obs))
    plain = Actor(14, 2, (8, 8))
    plain.load_state_dict({k: v for k, v in actor.state_dict().items() if k != "input_order"})
    np.testing.assert_array_equal(loaded.act(obs), plain.act(order(obs)))
    with pytest.raises(ValueError, match="target_relative_positions"):
        EgocentricOrder.from_layout([("own_cell", 2), ("other_cell", 2)])


def test_an_actor_with_a_hold_term_keeps_it_through_its_state_dict_and_stays_in_the_action_range() -> None:
    layout = [("own_position", 2), ("own_velocity", 2), ("target_relative_positions", 6),
              ("other_robot_relative_positions", 4)]
    hold = HoldTerm.from_layout(layout, radius=0.3, kp=3.0, kd=1.5)
    assert hold.spec == (4, 3, -1, 2, 0.3, 3.0, 1.5)
    actor = Actor(14, 2, (8, 8), hold=hold)
    loaded = actor_from_state_dict({k: v.clone() for k, v in actor.state_dict().items()})
    obs = np.random.default_rng(0).normal(scale=0.5, size=(50, 14)).astype(np.float32)
    plain = Actor(14, 2, (8, 8))
    plain.load_state_dict({k: v for k, v in actor.state_dict().items() if k != "hold_term"})
    held = np.abs(hold(obs)).sum(-1) > 0
    assert held.any() and not held.all()
    for x, base in zip(obs, hold(obs), strict=True):
        np.testing.assert_array_equal(loaded.act(x), np.clip(plain.act(x) + base, -1.0, 1.0))
        assert np.abs(loaded.act(x)).max() <= 1.0
    with pytest.raises(ValueError, match="own_velocity"):
        HoldTerm.from_layout([("target_relative_positions", 4)], radius=0.15, kp=3.0, kd=1.5)
    assigned = HoldTerm.from_layout(layout, radius=0.3, kp=3.0, kd=1.5, assigned=True)
    assert assigned.spec == (4, 3, -1, 2, 0.3, 3.0, 1.5, 10, 2) and assigned.assigned and not hold.assigned
    reloaded = actor_from_state_dict(Actor(14, 2, (8, 8), hold=assigned).state_dict())
    assert reloaded.hold is not None and reloaded.hold.spec == assigned.spec
    with pytest.raises(ValueError, match="other_robot_relative_positions"):
        HoldTerm.from_layout(layout[:3], radius=0.15, kp=3.0, kd=1.5, assigned=True)
