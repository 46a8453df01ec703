"""The documented force <-> velocity map against pymunk, and the one observation function."""

from __future__ import annotations

import numpy as np
import pytest

from tdec_sim.core.dynamics import HolonomicDynamics
from tdec_sim.core.scenarios import DynamicTargetsEnv, NavigationEnv
from tdec_sim.core.scenarios.navigation import navigation_observations


@pytest.mark.parametrize("substeps", [1, 4, 7])
def test_velocity_after_one_step_is_what_pymunk_integrates_for_a_free_robot(substeps):
    env = NavigationEnv(num_agents=1, half_extent=20.0, substeps=substeps)
    env.reset(options={"robot_positions": [[0.0, 0.0]], "target_positions": [[1.0, 1.0]]})
    dyn = env.dynamics
    rng = np.random.default_rng(0)
    for _ in range(20):
        v = env.snapshot().robot_velocities[0]
        action = rng.uniform(-1.2, 1.2, 2)  # beyond the limit too: both clip
        env.step({"robot1": action})
        np.testing.assert_allclose(env.snapshot().robot_velocities[0], dyn.velocity_after(v, action), atol=1e-12)


def test_the_paper_values_and_the_inverse():
    dyn = NavigationEnv().dynamics
    assert dyn.gain == pytest.approx(0.4503, abs=1e-4)
    assert dyn.top_speed == pytest.approx(1.801, abs=1e-3)
    v = np.array([0.3, -1.1])
    for action in ([0.2, -0.7], [1.0, -1.0], [0.0, 0.0]):
        np.testing.assert_allclose(dyn.action_for(v, dyn.velocity_after(v, action)), action, atol=1e-12)
    assert list(dyn.action_for(v, [50.0, -50.0])) == [1.0, -1.0], "an unreachable command saturates the force"
    free = HolonomicDynamics(5.0, 2.0, 0.0, 0.1, 4)
    assert free.gain == pytest.approx(0.25) and free.top_speed == float("inf")


@pytest.mark.parametrize("cls", [NavigationEnv, DynamicTargetsEnv])
def test_observations_from_world_state_are_the_scenario_observations(cls):
    env = cls(num_agents=4)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(5):
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
    snap = env.snapshot()
    velocities = snap.target_velocities if cls is DynamicTargetsEnv else None
    rebuilt = navigation_observations(snap.robot_positions, snap.robot_velocities, snap.target_positions, velocities)
    for i, name in enumerate(env.possible_agents):
        np.testing.assert_array_equal(rebuilt[i], obs[name])
    p = snap.robot_positions
    expected = np.concatenate([p[1], snap.robot_velocities[1], (snap.target_positions - p[1]).ravel(),
                               *([] if velocities is None else [velocities.ravel()]),
                               (p[[0, 2, 3]] - p[1]).ravel()]).astype(np.float32)
    np.testing.assert_allclose(rebuilt[1], expected, atol=1e-6)
