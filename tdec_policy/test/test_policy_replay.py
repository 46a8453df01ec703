"""Replay buffer: fields land where they belong, the ring wraps, sampling is seeded, state round-trips."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tdec_policy.core.replay import ReplayBuffer, TransitionStager


def _transition(i: int, n: int = 2, d: int = 3, m: int = 2, a: int = 2):
    obs = np.full((n, d), i, np.float32)
    act = np.full((n, a), i + 0.5, np.float32)
    reward = np.arange(n * m, dtype=np.float32).reshape(n, m) + 100 * i
    next_obs = obs + 1000
    next_act = act - 1000
    terminated = np.array([i % 2, 0], np.float32)
    return obs, act, reward, next_obs, next_act, terminated


def test_insert_and_sample_return_the_stored_fields() -> None:
    buf = ReplayBuffer(8, 2, 3, 2, act_dim=2, seed=0)
    for i in range(5):
        buf.add(*_transition(i))
    batch = buf.sample(64)
    i = batch.obs[:, 0, 0].long()
    assert set(i.tolist()) <= set(range(5)) and len(set(i.tolist())) == 5
    for b in range(64):
        obs, act, reward, next_obs, next_act, terminated = (torch.from_numpy(x) for x in _transition(int(i[b])))
        assert torch.equal(batch.obs[b], obs) and torch.equal(batch.act[b], act)
        assert torch.equal(batch.reward[b], reward) and torch.equal(batch.next_obs[b], next_obs)
        assert torch.equal(batch.next_act[b], next_act) and torch.equal(batch.terminated[b], terminated)


def test_ring_overwrites_the_oldest_and_discrete_actions_are_long() -> None:
    buf = ReplayBuffer(4, 2, 1, 1, act_dim=None, seed=0)
    for i in range(10):
        buf.add(np.full((2, 1), i), np.array([i % 5, 4 - i % 5]), np.zeros((2, 1)), np.zeros((2, 1)),
                np.array([1, 2]), np.zeros(2))
    assert len(buf) == 4 and buf.pos == 2
    batch = buf.sample(200)
    assert set(batch.obs[:, 0, 0].long().tolist()) == {6, 7, 8, 9}
    assert batch.act.dtype == torch.int64 and batch.act.shape == (200, 2)
    assert torch.equal(batch.act[:, 0], batch.obs[:, 0, 0].long() % 5)


def test_sampling_is_seeded_and_state_round_trips() -> None:
    def filled(seed: int) -> ReplayBuffer:
        buf = ReplayBuffer(16, 2, 3, 2, act_dim=2, seed=seed)
        for i in range(12):
            buf.add(*_transition(i))
        return buf

    a, b = filled(7), filled(7)
    assert torch.equal(a.sample(32).obs, b.sample(32).obs)
    assert not torch.equal(filled(8).sample(32).obs, filled(7).sample(32).obs)
    state = a.state_dict()
    c = ReplayBuffer(16, 2, 3, 2, act_dim=2, seed=123)
    c.load_state_dict(state)
    assert len(c) == 12 and c.pos == a.pos
    assert torch.equal(c.sample(32).reward, a.sample(32).reward)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(8, 2, 3, 2, act_dim=2).load_state_dict(state)


def test_stager_waits_for_next_actions_stores_terminal_at_once_and_bootstraps_truncation() -> None:
    got: list[tuple] = []
    stager = TransitionStager(lambda *t: got.append(t), np.zeros((2, 2), np.float32))
    obs = np.zeros((2, 3), np.float32)
    act = np.ones((2, 2), np.float32)
    stager.stage(obs, act, np.zeros((2, 1)), obs, np.zeros(2))
    assert not got and stager.pending
    with pytest.raises(RuntimeError):
        stager.stage(obs, act, np.zeros((2, 1)), obs, np.zeros(2))
    stager.complete(np.full((2, 2), 7.0))
    assert len(got) == 1 and np.all(got[0][4] == 7.0) and not stager.pending
    stager.stage(obs, act, np.zeros((2, 1)), obs, np.ones(2))  # terminated: no next action needed
    assert len(got) == 2 and np.all(got[1][4] == 0.0)
    stager.stage(obs, act, np.zeros((2, 1)), obs, np.zeros(2), bootstrap_act=np.full((2, 2), 3.0))
    assert len(got) == 3 and np.all(got[2][4] == 3.0) and not stager.pending
