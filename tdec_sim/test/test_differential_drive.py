"""Differential-drive robots: the unicycle law, and the scenarios' unicycles in pymunk."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tdec_sim.core.dynamics import UnicycleLimits, unicycle_command
from tdec_sim.core.scenarios import DynamicTargetsEnv, NavigationEnv, make_env

LIMITS = UnicycleLimits(max_linear_speed=1.0, max_angular_speed=2.0, heading_gain=5.0)


def polar(speed: float, angle: float) -> list[float]:
    return [speed * math.cos(angle), speed * math.sin(angle)]


def test_the_law_drives_forward_scaled_by_the_cosine_and_turns_towards_the_velocity():
    desired = np.array([polar(0.5, 0.3), polar(0.5, 0.3 + math.pi / 3), polar(3.0, 0.3), [0.0, 0.0],
                        polar(0.5, 0.3 + 2.0), polar(0.5, 0.3 - 0.2)])
    linear, angular = unicycle_command(desired, np.full(6, 0.3), LIMITS)
    np.testing.assert_allclose(linear, [0.5, 0.25, 1.0, 0.0, 0.0, 0.5 * math.cos(0.2)], atol=1e-12)
    # aligned: no turn; 60 degrees: 5 x pi/3 clipped to 2; facing 115 degrees away: turn on the spot, no reverse
    np.testing.assert_allclose(angular, [0.0, 2.0, 0.0, 0.0, 2.0, -1.0], atol=1e-12)


def test_the_heading_error_takes_the_short_way_round():
    linear, angular = unicycle_command(np.array([polar(1.0, math.radians(-170))]), np.array([math.radians(170)]),
                                       LIMITS)
    assert angular[0] == pytest.approx(5.0 * math.radians(20))
    assert linear[0] == pytest.approx(math.cos(math.radians(20)))


@pytest.mark.parametrize("cls", [NavigationEnv, DynamicTargetsEnv])
def test_a_seed_gives_both_drives_the_same_robots_and_targets(cls):
    holonomic, differential = cls(), cls(drive="differential")
    holonomic.reset(seed=11)
    differential.reset(seed=11)
    a, b = holonomic.snapshot(), differential.snapshot()
    np.testing.assert_array_equal(a.robot_positions, b.robot_positions)
    np.testing.assert_array_equal(a.target_positions, b.target_positions)
    assert np.ptp(b.robot_headings) > 0.0 and not a.robot_headings.any()  # drawn for unicycles only


def test_a_unicycle_follows_the_law_on_its_heading_and_integrates_the_turn_rate():
    env = NavigationEnv(num_agents=1, half_extent=20.0, drive="differential")
    env.reset(options={"robot_positions": [[0.0, 0.0]], "target_positions": [[1.0, 1.0]], "robot_headings": [0.5]})
    rng = np.random.default_rng(0)
    for _ in range(30):
        before = env.snapshot()
        action = rng.uniform(-1.0, 1.0, 2)
        desired = env.dynamics.velocity_after(before.robot_velocities, action)
        linear, angular = unicycle_command(desired, before.robot_headings, env.unicycle_limits)
        env.step({"robot1": action})
        after = env.snapshot()
        heading = before.robot_headings[0] + angular[0] * env.dt
        assert math.remainder(after.robot_headings[0] - heading, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
        assert after.robot_angular_velocities[0] == pytest.approx(angular[0], abs=1e-12)
        np.testing.assert_allclose(after.robot_velocities[0], polar(linear[0], after.robot_headings[0]), atol=1e-9)
        moved = np.linalg.norm(after.robot_positions[0] - before.robot_positions[0])
        assert moved <= env.dt * max(linear[0], np.linalg.norm(before.robot_velocities[0])) + 1e-9


def test_walls_and_robots_stop_unicycles_without_bouncing_them():
    env = NavigationEnv(num_agents=2, drive="differential")
    env.reset(options={"robot_positions": [[0.0, 0.0], [-0.5, 0.0]], "target_positions": [[0.0, 0.5]] * 2,
                       "robot_headings": [0.0, 0.0]})
    collisions = 0
    for _ in range(30):  # both full ahead (+x): robot 2 runs into robot 1, robot 1 into the wall at x = 1
        *_, infos = env.step({"robot1": [1.0, 0.0], "robot2": [1.0, 0.0]})
        collisions += infos["robot2"]["collisions"]
    snap = env.snapshot()
    wall = env.half_extent - env.robot_radius
    assert snap.robot_positions[0, 0] == pytest.approx(wall, abs=0.01)
    assert snap.robot_positions[1, 0] == pytest.approx(wall - 2 * env.robot_radius, abs=0.02)
    np.testing.assert_allclose(snap.robot_velocities, 0.0, atol=0.01)  # pressed against, not bouncing off
    assert collisions >= 1


def test_a_held_command_replaces_the_law_for_one_step_within_the_limits():
    env = NavigationEnv(num_agents=1, drive="differential", max_linear_speed=0.5, max_angular_speed=1.0)
    env.reset(options={"robot_positions": [[0.0, 0.0]], "target_positions": [[0.5, 0.5]], "robot_headings": [0.0]})
    env.hold_unicycle_command(0, 2.0, -3.0)
    env.step({"robot1": [0.0, 1.0]})  # the action alone would turn left on the spot
    snap = env.snapshot()
    assert snap.robot_angular_velocities[0] == pytest.approx(-1.0) and snap.robot_headings[0] == pytest.approx(-0.1)
    assert np.linalg.norm(snap.robot_velocities[0]) == pytest.approx(0.5)
    env.step({"robot1": [0.0, 0.0]})  # gone after one step: the law on a zero action keeps 75 % of the speed
    assert np.linalg.norm(env.snapshot().robot_velocities[0]) == pytest.approx(0.375)
    with pytest.raises(RuntimeError, match="differential"):
        NavigationEnv().hold_unicycle_command(0, 0.1, 0.0)


def test_the_drive_and_its_limits_are_checked():
    with pytest.raises(ValueError, match="drive must be one of"):
        make_env("navigation", drive="mecanum")
    with pytest.raises(ValueError, match="positive"):
        make_env("navigation", drive="differential", max_angular_speed=0.0)
    with pytest.raises(ValueError, match="robot_headings"):
        make_env("navigation", drive="differential").reset(options={"robot_headings": [0.0]})
    with pytest.raises(ValueError, match="does not take"):
        make_env("treasure_hunt", drive="differential")
