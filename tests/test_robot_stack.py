"""The world as a robot stack sees it: Twist in, Odometry and the targets' PoseArray out, in REP 105 frames."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, Twist
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile
from test_world_node import world_args
from visualization_msgs.msg import MarkerArray

from harness import Probe
from tdec_msgs.msg import EpisodeStats
from tdec_sim.core.scenarios import make_env
from tdec_sim.ros.frames import EXACT_VARIANCE
from tdec_sim.ros.plumbing import MARKER_QOS, STATE_QOS, STATS_QOS, TARGETS_QOS


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    yield p
    p.close()


def position(msg: Odometry) -> np.ndarray:
    return np.array([msg.pose.pose.position.x, msg.pose.pose.position.y])


def velocity(msg: Odometry) -> np.ndarray:
    return np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y])


def test_a_twist_drives_a_robot_to_a_point_and_the_watchdog_stops_it(processes, probe):
    odom = probe.collect(Odometry, "/robot1/odom", STATE_QOS)
    targets = probe.collect(PoseArray, "/targets", TARGETS_QOS)
    cmd = probe.node.create_publisher(Twist, "/robot1/cmd_vel", QoSProfile(depth=10))  # `ros2 topic pub`'s QoS
    processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation_realtime.yaml", num_agents=1, rate=50.0, watchdog_timeout=0.3, episode_length=100_000))
    probe.spin_until(lambda: cmd.get_subscription_count() > 0 and len(odom) > 2, 30, "the world's cmd_vel and odom")

    first = odom[-1]
    assert (first.header.frame_id, first.child_frame_id) == ("world", "robot1/base_link")
    for covariance in (first.pose.covariance, first.twist.covariance):  # exact state: a tiny diagonal variance
        np.testing.assert_array_equal(np.reshape(covariance, (6, 6)), EXACT_VARIANCE * np.eye(6))
    probe.spin_until(lambda: bool(targets), 10, "the targets")
    assert targets[-1].header.frame_id == "world" and len(targets[-1].poses) == 1

    def drive(command, until, what: str, timeout: float = 30.0) -> None:
        """Publish a Twist computed from each new odometry message until ``until()``."""
        seen = len(odom)

        def step() -> bool:
            nonlocal seen
            if len(odom) > seen:
                seen = len(odom)
                vx, vy = command(odom[-1])
                cmd.publish(Twist(linear=type(Twist().linear)(x=float(vx), y=float(vy))))
            return until()

        probe.spin_until(step, timeout, what)

    # A constant reachable command is tracked exactly within one step (deadbeat), away from the walls.
    centre = np.array([0.0, -0.4])
    drive(lambda m: np.clip(2.0 * (centre - position(m)), -0.8, 0.8),
          lambda: np.linalg.norm(position(odom[-1]) - centre) < 0.02, "the robot to reach the straight run")
    start = len(odom)
    drive(lambda m: (0.3, 0.0), lambda: len(odom) > start + 20, "20 steps at 0.3 m/s")
    tracked = [velocity(m) for m in odom[start + 5 : start + 20]]
    np.testing.assert_allclose(tracked, [[0.3, 0.0]] * len(tracked), atol=1e-6)

    goal = np.array([-0.5, 0.6])
    drive(lambda m: np.clip(2.0 * (goal - position(m)), -0.8, 0.8),
          lambda: np.linalg.norm(position(odom[-1]) - goal) < 0.01 and np.linalg.norm(velocity(odom[-1])) < 0.02,
          "the robot to come to rest at the goal")
    arrived = position(odom[-1])

    # Commands stop: the last one (< 0.02 m/s) is held for the watchdog's 0.3 s of wall time (15 steps at
    # 50 Hz), then the force is zeroed and damping stops the robot near where it was.
    stopped = len(odom)
    probe.spin_until(lambda: len(odom) > stopped + 60, 10, "odometry after the commands stopped")
    assert np.linalg.norm(velocity(odom[-1])) < 1e-3
    assert np.linalg.norm(position(odom[-1]) - arrived) < 0.05


def test_lockstep_ignores_twists_and_says_so(processes, probe):
    stats = probe.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
    cmd = probe.node.create_publisher(Twist, "/robot1/cmd_vel", QoSProfile(depth=10))
    world = processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation.yaml", num_agents=1, wait_for_agents=False, min_observation_subscribers=0, min_stats_subscribers=1,
        action_timeout=0.05, first_action_timeout=0.05, episode_length=30, max_episodes=1))
    probe.spin_until(lambda: cmd.publish(Twist(linear=type(Twist().linear)(x=1.0))) or bool(stats), 30, "the episode")
    assert stats[0].missing_actions == 30, "a Twist is no action in lockstep"
    assert world.wait(10) == 0
    assert "velocity commands drive a realtime world" in processes.log_of(world)


def test_the_dynamics_the_world_tracks_are_the_scenarios():
    """cmd_vel's controller inverts HolonomicDynamics; it must be the scenario's own (gain 5, damping 0.25)."""
    dyn = make_env("navigation").dynamics
    assert (dyn.force_gain, dyn.damping, dyn.dt, dyn.substeps) == (5.0, 0.25, 0.1, 4)
    assert math.isclose(dyn.top_speed, 1.801, abs_tol=1e-3)


def yaw(msg: Odometry) -> float:
    q = msg.pose.pose.orientation
    assert q.x == 0.0 and q.y == 0.0, "a planar robot's orientation is a yaw"
    return 2.0 * math.atan2(q.z, q.w)


def stamp(msg: Odometry) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_a_differential_world_reads_linear_x_and_angular_z_and_publishes_the_heading(processes, probe):
    odom = probe.collect(Odometry, "/robot1/odom", STATE_QOS)
    markers = probe.collect(MarkerArray, "/world/markers", MARKER_QOS)
    cmd = probe.node.create_publisher(Twist, "/robot1/cmd_vel", QoSProfile(depth=10))
    processes.ros2_run("tdec_sim", "world", *world_args(  # seed 0: robot 1 starts at (0.23, -0.39), clear of walls
        "navigation_realtime.yaml", num_agents=1, rate=50.0, watchdog_timeout=0.3, episode_length=100_000,
        drive="differential", max_angular_speed=2.0))
    probe.spin_until(lambda: cmd.get_subscription_count() > 0 and len(odom) > 2, 30, "the world's cmd_vel and odom")
    assert abs(yaw(odom[-1])) > 0.0, "unicycles start at a random heading"

    # 0.2 m/s ahead, 3 rad/s (over the 2 rad/s limit) and a linear.y a unicycle cannot follow.
    command = Twist(linear=type(Twist().linear)(x=0.2, y=0.5), angular=type(Twist().angular)(z=3.0))
    start = len(odom)
    probe.spin_until(lambda: cmd.publish(command) or len(odom) > start + 30, 30, "30 steps of a turning unicycle")
    driven = odom[start + 5:]  # the command holds from the step after it arrived
    for msg in driven:
        assert msg.twist.twist.linear.x == pytest.approx(0.2, abs=1e-9)
        assert msg.twist.twist.linear.y == pytest.approx(0.0, abs=1e-9), "linear.y is ignored: no sideways motion"
        assert msg.twist.twist.angular.z == pytest.approx(2.0), "angular.z is clipped to max_angular_speed"
    steps = 0
    for before, after in itertools.pairwise(driven):
        if stamp(after) - stamp(before) != 100_000_000:  # consecutive steps only (0.1 s of simulated time)
            continue
        steps += 1
        assert math.remainder(yaw(after) - yaw(before) - 2.0 * 0.1, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
        chord = 2 * 0.1 * math.sin(0.1)  # a 0.02 m arc of radius v / omega = 0.1 m turning 0.2 rad
        assert np.linalg.norm(position(after) - position(before)) == pytest.approx(chord, rel=0.01)
    assert steps >= 10
    probe.spin_until(lambda: bool(markers), 10, "the markers")
    arrows = [m for m in markers[-1].markers if m.ns == "headings"]
    assert len(arrows) == 1 and arrows[0].type == arrows[0].ARROW, "RViz shows each unicycle's heading"
