"""Simulation C: elastic, constant-speed targets that ignore the robots."""

from __future__ import annotations

import numpy as np
import pytest

from tdec_sim.core.scenarios import REWARD_VECTOR_KEY, DynamicTargetsEnv, NavigationEnv

TR = 0.05  # target radius


def _still(env):
    return {a: np.zeros(2, np.float32) for a in env.possible_agents}


def test_targets_keep_their_speed_and_stay_in_the_room():
    env = DynamicTargetsEnv(num_agents=6, target_speed=0.8, target_radius=0.1, half_extent=0.8, max_steps=600)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    start = env.snapshot().target_positions
    bounced = np.zeros(6, dtype=bool)
    previous = env.snapshot().target_velocities
    for _ in range(600):
        env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
        snap = env.snapshot()
        np.testing.assert_allclose(np.linalg.norm(snap.target_velocities, axis=1), 0.8, rtol=1e-9)
        # centres stay inside the walls up to the depth one substep can push into them
        assert np.abs(snap.target_positions).max() <= 0.8 - 0.1 + 0.8 * env.dt / env.substeps + 1e-3
        bounced |= (np.sign(snap.target_velocities) != np.sign(previous)).any(axis=1)
        previous = snap.target_velocities
    assert bounced.all()
    assert not np.allclose(env.snapshot().target_positions, start)


def test_wall_bounce_is_a_mirror_reflection():
    env = DynamicTargetsEnv(num_agents=1, max_steps=30)
    env.reset(
        options={
            "robot_positions": [[-0.7, -0.7]],
            "target_positions": [[0.5, 0.0]],
            "target_velocities": [[0.6, 0.3]],
        }
    )
    for _ in range(30):
        env.step(_still(env))
    v = env.snapshot().target_velocities[0]
    np.testing.assert_allclose(v, [-0.6, 0.3], atol=1e-9)


def test_targets_collide_elastically_with_each_other():
    env = DynamicTargetsEnv(num_agents=2, max_steps=20)
    env.reset(
        options={
            "robot_positions": [[-0.7, 0.7], [0.7, 0.7]],
            "target_positions": [[-0.3, 0.0], [0.3, 0.0]],
            "target_velocities": [[0.5, 0.0], [-0.5, 0.0]],
        }
    )
    for _ in range(10):
        env.step(_still(env))
    v = env.snapshot().target_velocities
    np.testing.assert_allclose(v, [[-0.5, 0.0], [0.5, 0.0]], atol=1e-9)  # equal masses swap velocities


def test_robots_do_not_deflect_targets():
    env = DynamicTargetsEnv(num_agents=1, max_steps=10)
    env.reset(
        options={
            "robot_positions": [[0.0, 0.0]],
            "target_positions": [[-0.5, 0.0]],
            "target_velocities": [[0.5, 0.0]],
        }
    )
    for _ in range(10):
        env.step(_still(env))
    snap = env.snapshot()
    np.testing.assert_allclose(snap.target_velocities, [[0.5, 0.0]], atol=1e-12)
    np.testing.assert_allclose(snap.target_positions, [[0.0, 0.0]], atol=1e-9)  # passed right through
    np.testing.assert_array_equal(snap.robot_positions, [[0.0, 0.0]])


def test_target_velocities_follow_the_target_positions_in_the_observation():
    env = DynamicTargetsEnv()
    obs, _ = env.reset(seed=0)
    assert env.observation_layout() == [
        ("own_position", 2),
        ("own_velocity", 2),
        ("target_relative_positions", 8),
        ("target_velocities", 8),
        ("other_robot_relative_positions", 6),
    ]
    for _ in range(3):
        obs, _, _, _, _ = env.step(_still(env))
    snap = env.snapshot()
    for i, a in enumerate(env.possible_agents):
        np.testing.assert_allclose(obs[a][4:12], (snap.target_positions - snap.robot_positions[i]).ravel(), atol=1e-6)
        np.testing.assert_allclose(obs[a][12:20], snap.target_velocities.ravel(), atol=1e-6)


def test_rewards_are_the_navigation_decomposition():
    """Same geometry, same eq. (38): the reward code is shared, not copied."""
    positions = {"robot_positions": [[0.0, 0.0], [2 * 0.15 - 0.02, 0.0]], "target_positions": [[0.5, 0.5], [-0.5, 0.5]]}
    moving = DynamicTargetsEnv(num_agents=2, target_speed=0.0)
    static = NavigationEnv(num_agents=2)
    moving.reset(options={**positions, "target_velocities": [[0.0, 0.0], [0.0, 0.0]]})
    static.reset(options=positions)
    _, r_moving, _, _, i_moving = moving.step(_still(moving))
    _, r_static, _, _, i_static = static.step(_still(static))
    assert r_moving == r_static
    for a in moving.possible_agents:
        np.testing.assert_array_equal(i_moving[a][REWARD_VECTOR_KEY], i_static[a][REWARD_VECTOR_KEY])
    assert i_moving["robot1"][REWARD_VECTOR_KEY][0] < -1.0  # collision penalty included


def test_random_targets_spawn_apart_with_the_set_speed():
    env = DynamicTargetsEnv(num_agents=5, target_speed=0.3)
    for seed in range(10):
        env.reset(seed=seed)
        snap = env.snapshot()
        np.testing.assert_allclose(np.linalg.norm(snap.target_velocities, axis=1), 0.3)
        d = np.linalg.norm(snap.target_positions[:, None] - snap.target_positions[None], axis=2) + np.eye(5)
        assert d.min() > 2 * TR
    with pytest.raises(ValueError):
        DynamicTargetsEnv(target_speed=-1.0)
