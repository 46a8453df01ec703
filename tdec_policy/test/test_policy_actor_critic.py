"""The fused MADPG(-TDec) update equals its readable autograd reference (eqs. 30-33), update after update.

Both learners start from the same seed and replay, so every difference is the update code's. One
update shows little: the target networks start as copies of the online ones and Adam's first
step is lr * sign(g). Hence K consecutive updates, after which the online parameters, the
target parameters and both optimisers' moments and step counts must agree.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from tdec_policy.core.algos import make_algo
from tdec_policy.core.algos.actor_critic import ActorCritic
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.spec import EnvSpec

N, M, BATCH = 3, 2, 16
K = 4  # consecutive updates compared


def _spec(n: int = N, m: int = M) -> EnvSpec:
    return EnvSpec(agents=tuple(f"robot{i + 1}" for i in range(n)), obs_dim=5, num_tasks=m,
                   task_names=tuple(f"t{k}" for k in range(m)), continuous=True, act_dim=2, num_actions=0,
                   act_low=(-1.0, -1.0), act_high=(1.0, 1.0))


def _learner(algo: str = "madpg_tdec", transitions: int = 50, **overrides: object) -> ActorCritic:
    """A learner whose replay holds the same random transitions for every call (same seed)."""
    torch.set_num_threads(1)
    cfg = AlgoConfig(batch_size=BATCH, hidden_sizes=(8, 8), gamma=0.9, **overrides)  # type: ignore[arg-type]
    learner = make_algo(algo, _spec(), cfg, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(transitions):
        learner.add_transition(rng.normal(size=(N, 5)), rng.uniform(-1, 1, (N, 2)), rng.normal(size=(N, M)),
                               rng.normal(size=(N, 5)), rng.uniform(-1, 1, (N, 2)),
                               (rng.random(N) < 0.2).astype(np.float32))
    assert isinstance(learner, ActorCritic)
    return learner


def _assert_same_state(a: ActorCritic, b: ActorCritic) -> None:
    sa, sb = a.state_dict()["modules"], b.state_dict()["modules"]
    torch.testing.assert_close(sa["theta"], sb["theta"], rtol=1e-5, atol=1e-6, msg="online parameters")
    torch.testing.assert_close(sa["theta_target"], sb["theta_target"], rtol=1e-5, atol=1e-6, msg="target parameters")
    for opt in ("actor_opt", "critic_opt"):
        assert sa[opt]["steps"] == sb[opt]["steps"], f"{opt} step"
        torch.testing.assert_close(sa[opt]["exp_avg"], sb[opt]["exp_avg"], rtol=1e-4, atol=1e-7, msg=f"{opt} exp_avg")
        torch.testing.assert_close(sa[opt]["exp_avg_sq"], sb[opt]["exp_avg_sq"], rtol=1e-4, atol=1e-9,
                                   msg=f"{opt} exp_avg_sq")


@pytest.mark.cross_cpu
@pytest.mark.parametrize("max_grad_norm", [0.0, 0.05])
@pytest.mark.parametrize("peers", ["policy", "replay"])
@pytest.mark.parametrize("algo", ["madpg_tdec", "madpg"])
def test_fused_update_equals_the_reference_over_consecutive_updates(algo: str, peers: str,
                                                                    max_grad_norm: float) -> None:
    fused = _learner(algo, max_grad_norm=max_grad_norm, peer_next_actions=peers)
    reference = _learner(algo, max_grad_norm=max_grad_norm, peer_next_actions=peers, update_impl="reference")
    for _ in range(K):
        got, want = fused.update(), reference.update()
        assert got == pytest.approx(want, rel=1e-4, abs=1e-6)
    _assert_same_state(fused, reference)
    assert fused.state_dict()["modules"]["actor_opt"]["steps"] == K
    # The targets moved, but only by the soft update: far from the online parameters.
    state = fused.state_dict()["modules"]
    assert 0 < (state["theta_target"] - state["theta"]).abs().max() < 1.0
    for key, value in fused.loss_breakdown().items():
        np.testing.assert_allclose(value, reference.loss_breakdown()[key], rtol=1e-4, atol=1e-6)


@pytest.mark.cross_cpu
@pytest.mark.parametrize(("peers", "penalty"), [("policy", 0.0), ("replay", 0.0), ("policy", 0.5)])
def test_one_update_has_the_gradients_of_the_reference(peers: str, penalty: float) -> None:
    """The sharpest diagnostic: per-parameter gradients of one update, before Adam scales them."""
    fused = _learner(peer_next_actions=peers, actor_preact_penalty=penalty)
    reference = _learner(peer_next_actions=peers, actor_preact_penalty=penalty, update_impl="reference")
    assert fused.update() == pytest.approx(reference.update(), rel=1e-4, abs=1e-6)
    ref_grad = torch.cat([p.grad.reshape(-1) for p in [*reference.actor.parameters(), *reference.critic.parameters()]])
    torch.testing.assert_close(fused._grad, ref_grad, rtol=1e-4, atol=1e-6)


def test_checkpoints_carry_over_between_the_two_update_codes() -> None:
    fused, reference = _learner(), _learner(update_impl="reference")
    for _ in range(2):
        fused.update()
    reference.load_state_dict(fused.state_dict(include_replay=True))
    _assert_same_state(fused, reference)
    for _ in range(2):
        fused.update()
        reference.update()
    _assert_same_state(fused, reference)
    again = _learner()
    again.load_state_dict(reference.state_dict(include_replay=True))
    _assert_same_state(again, reference)


def test_unknown_update_impl_or_peer_reading_is_refused() -> None:
    with pytest.raises(ValueError, match="update_impl"):
        _learner(update_impl="autograd")
    with pytest.raises(ValueError, match="peer_next_actions"):
        _learner(peer_next_actions="taken")


def test_holistic_critics_each_regress_an_equal_share_of_the_holistic_reward() -> None:
    """madpg with K critics: K members per agent, every one's reward R / K; the update codes still agree."""
    learner = _learner("madpg", holistic_critics=2)
    raw = learner.buffer.sample(BATCH)
    learner.buffer.sample = lambda _size: dataclasses.replace(raw)  # type: ignore[method-assign]
    share = learner.sample().reward
    assert share.shape == (BATCH, N, 2) and learner.num_tasks == 2
    torch.testing.assert_close(share, raw.reward.sum(-1, keepdim=True).div(2).expand(-1, -1, 2))
    assert learner.critic.layers[0].weight.shape[0] == N * 2

    fused, reference = _learner("madpg", holistic_critics=2), _learner("madpg", holistic_critics=2,
                                                                        update_impl="reference")
    for _ in range(K):
        assert fused.update() == pytest.approx(reference.update(), rel=1e-4, abs=1e-6)
    _assert_same_state(fused, reference)


def test_holistic_critics_are_refused_for_madpg_tdec_and_below_one() -> None:
    with pytest.raises(ValueError, match="holistic_critics"):
        _learner("madpg_tdec", holistic_critics=2)
    with pytest.raises(ValueError, match="holistic_critics"):
        _learner("madpg", holistic_critics=0)


def test_policy_is_the_default_reading_of_the_peers_next_actions() -> None:
    assert AlgoConfig().peer_next_actions == "policy" and AlgoConfig().update_impl == "fused"


def _replace_next_actions(learner: ActorCritic, next_act: np.ndarray) -> None:
    size = len(learner.buffer)
    learner.buffer.next_act[:size] = next_act[:size]


def _target_actor_outputs(learner: ActorCritic) -> np.ndarray:
    """pi_j'(s'_j) for every stored transition and agent j: [size, N, A]."""
    next_obs = torch.from_numpy(learner.buffer.next_obs[: len(learner.buffer)].copy())
    with torch.no_grad():
        return learner.actor_target(next_obs.transpose(0, 1)).transpose(0, 1).numpy()


@pytest.mark.parametrize("impl", ["fused", "reference"])
def test_policy_reading_uses_each_peers_target_actor_on_its_own_next_observation(impl: str) -> None:
    """Replay next actions equal to pi_j'(s'_j): the readings agree; random ones: they differ."""
    policy, replay = _learner(update_impl=impl), _learner(update_impl=impl, peer_next_actions="replay")
    assert policy.update()["critic_loss"] != pytest.approx(replay.update()["critic_loss"], rel=1e-3)
    gap = policy.state_dict()["modules"]["theta"] - replay.state_dict()["modules"]["theta"]
    assert gap[policy._critic_slice].abs().max() > 1e-4, "the critics regressed on different targets"

    # Stored next actions set to the target actors' outputs at each peer's own next observation.
    # One update is compared: afterwards the target actors have moved (by tau) and no longer match.
    policy, replay = _learner(update_impl=impl), _learner(update_impl=impl, peer_next_actions="replay")
    _replace_next_actions(replay, _target_actor_outputs(replay))
    policy.update()
    replay.update()
    _assert_same_state(policy, replay)

    # Under "policy" the stored next actions are not read at all.
    unread = _learner(update_impl=impl)
    _replace_next_actions(unread, np.full((len(unread.buffer), N, 2), 0.9, np.float32))
    unread.update()
    _assert_same_state(policy, unread)


def test_preactivation_penalty_pulls_a_saturated_actor_back() -> None:
    """Under a saturated tanh the critic's gradient vanishes; the penalty's points every output back to 0."""
    moves = {}
    for penalty in (0.0, 1.0):
        learner = _learner(actor_preact_penalty=penalty)
        bias = learner.actor.layers[-1].bias
        with torch.no_grad():
            bias.add_(6.0)  # every action component near tanh(6) = 0.99998
        before = bias.detach().clone()
        learner.update()
        moves[penalty] = (bias.detach() - before).reshape(-1)
    assert (moves[1.0] < 0).all()  # Adam's first step: lr against the sign of the gradient, all towards 0
    assert (moves[0.0] > 0).any()  # without it, some outputs are pushed further into saturation
