"""Theorem 1: for a fixed policy, the sub-Q functions learned on r_k sum to the holistic Q on sum_k r_k."""

from __future__ import annotations

import numpy as np
import pytest

from tdec_sim.core.scenarios import make_env


def test_exact_policy_evaluation_decomposes_on_a_random_mdp() -> None:
    rng = np.random.default_rng(0)
    s, a, m, gamma = 6, 3, 3, 0.9
    p = rng.dirichlet(np.ones(s), size=(s, a))  # P[s, a, s']
    r = rng.normal(size=(m, s, a))  # r_k(s, a)
    pi = rng.dirichlet(np.ones(a), size=s)  # fixed stochastic policy pi(a | s)
    # Q = r + gamma * P Pi Q  ->  (I - gamma * P Pi) Q = r, over the S*A state-action pairs.
    p_pi = np.einsum("xay,yb->xayb", p, pi).reshape(s * a, s * a)
    solve = np.linalg.inv(np.eye(s * a) - gamma * p_pi)
    q_sub = np.stack([solve @ r[k].reshape(-1) for k in range(m)])
    q_holistic = solve @ r.sum(0).reshape(-1)
    np.testing.assert_allclose(q_sub.sum(0), q_holistic, rtol=1e-10, atol=1e-10)


@pytest.mark.cross_cpu
def test_tabular_td_evaluation_on_treasure_hunt_decomposes() -> None:
    """Sample-based TD(0) evaluation of a fixed random joint policy with the env's own reward vectors."""
    env = make_env("treasure_hunt")
    rng = np.random.default_rng(1)
    agent = "robot1"
    q_sub = np.zeros((2, 36**2, 25))  # Q_k(s, joint action) of robot1, k = target1, target2
    q_hol = np.zeros((36**2, 25))
    alpha, gamma = 0.2, 0.9
    policy = rng.dirichlet(np.ones(25), size=36**2)  # fixed joint policy per state
    for episode in range(300):
        env.reset(seed=episode)
        s = env.state_index(agent)
        joint = rng.choice(25, p=policy[s])
        while env.agents:
            _, rewards, terms, _, infos = env.step({"robot1": int(joint // 5), "robot2": int(joint % 5)})
            s2 = env.state_index(agent)
            joint2 = rng.choice(25, p=policy[s2])
            cont = 0.0 if terms[agent] else 1.0
            vec = infos[agent]["reward_vector"]
            for k in range(2):
                q_sub[k, s, joint] += alpha * (vec[k] + gamma * cont * q_sub[k, s2, joint2] - q_sub[k, s, joint])
            q_hol[s, joint] += alpha * (rewards[agent] + gamma * cont * q_hol[s2, joint2] - q_hol[s, joint])
            s, joint = s2, joint2
    assert np.abs(q_hol).max() > 1.0  # the tables did learn something
    np.testing.assert_allclose(q_sub.sum(0), q_hol, rtol=1e-9, atol=1e-9)
