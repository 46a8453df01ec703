"""Ensembles equal their looped per-member layers; the hand-written backward equals autograd."""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F

from tdec_policy.core.algos import make_algo
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.nets import (
    Actor,
    EnsembleLinear,
    EnsembleMLP,
    actor_forward_numpy,
    actor_from_state_dict,
    actor_state_dict,
    backward,
    forward_cached,
    numpy_views,
)
from tdec_policy.core.spec import EnvSpec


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


def _spec(n: int, m: int) -> EnvSpec:
    return EnvSpec(agents=tuple(f"robot{i + 1}" for i in range(n)), obs_dim=5, num_tasks=m,
                   task_names=tuple(f"t{k}" for k in range(m)), continuous=True, act_dim=2, num_actions=0,
                   act_low=(-1.0, -1.0), act_high=(1.0, 1.0))


def test_madpg_tdec_update_gradients_equal_an_autograd_reference() -> None:
    """One fused update = eqs. 30-33 written plainly with autograd, per agent and task."""
    n, m, b = 3, 2, 16
    cfg = AlgoConfig(batch_size=b, hidden_sizes=(8, 8), gamma=0.9)
    learner = make_algo("madpg_tdec", _spec(n, m), cfg, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        learner.add_transition(rng.normal(size=(n, 5)), rng.uniform(-1, 1, (n, 2)), rng.normal(size=(n, m)),
                               rng.normal(size=(n, 5)), rng.uniform(-1, 1, (n, 2)),
                               (rng.random(n) < 0.2).astype(np.float32))
    actor0, critic0 = copy.deepcopy(learner.actor), copy.deepcopy(learner.critic)
    actor_t, critic_t = copy.deepcopy(learner.actor_target), copy.deepcopy(learner.critic_target)
    rng_state = learner.buffer.rng.bit_generator.state
    batch = learner.buffer.sample(b)
    learner.buffer.rng.bit_generator.state = rng_state
    learner.update()
    grad = learner._grad.clone()

    def q_of(critic, i, k, obs_i, joint):  # Q_k^i via member i*M + k
        x = torch.cat([obs_i, joint], -1)
        h = x
        for j, layer in enumerate(critic.layers):
            h = h @ layer.weight[i * m + k] + layer.bias[i * m + k, 0]
            if j < len(critic.layers) - 1:
                h = torch.relu(h)
        return h[:, 0]

    def joint_for(i, own, acts):  # [a_i, a_peers in robot order]
        return torch.cat([own] + [acts[:, j] for j in range(n) if j != i], -1)

    critic_loss = 0.0
    for i in range(n):
        with torch.no_grad():
            next_pi = actor_t(batch.next_obs.transpose(0, 1))[i]
        for k in range(m):
            with torch.no_grad():
                q_next = q_of(critic_t, i, k, batch.next_obs[:, i], joint_for(i, next_pi, batch.next_act))
                y = batch.reward[:, i, k] + 0.9 * (1 - batch.terminated[:, i]) * q_next
            q = q_of(critic0, i, k, batch.obs[:, i], joint_for(i, batch.act[:, i], batch.act))
            critic_loss = critic_loss + (q - y).square().mean()
    critic_loss.backward()
    ref_critic = torch.cat([p.grad.reshape(-1) for p in critic0.parameters()])
    n_actor = sum(p.numel() for p in actor0.parameters())
    torch.testing.assert_close(grad[n_actor:], ref_critic, rtol=1e-4, atol=1e-5)

    critic1 = learner.critic  # the actor step uses the critics after their update
    pi = actor0(batch.obs.transpose(0, 1))
    actor_loss = 0.0
    for i in range(n):
        for k in range(m):
            q = q_of(critic1, i, k, batch.obs[:, i], joint_for(i, pi[i], batch.act))
            actor_loss = actor_loss - q.mean()
    actor_loss.backward(inputs=list(actor0.parameters()))
    ref_actor = torch.cat([p.grad.reshape(-1) for p in actor0.parameters()])
    torch.testing.assert_close(grad[:n_actor], ref_actor, rtol=1e-4, atol=1e-5)


def test_actor_act_in_numpy_equals_the_torch_forward_also_after_new_weights_are_loaded() -> None:
    torch.manual_seed(0)
    actor, other = Actor(14, 2, (32, 32)), Actor(14, 2, (32, 32))
    obs = np.random.default_rng(0).normal(size=14).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(actor.act(obs), actor(torch.from_numpy(obs)).numpy(), rtol=1e-5, atol=1e-6)
        actor.load_state_dict(other.state_dict())  # how an agent takes a new policy version
        np.testing.assert_allclose(actor.act(obs), other(torch.from_numpy(obs)).numpy(), rtol=1e-5, atol=1e-6)
    assert actor.act(obs).shape == (2,)
