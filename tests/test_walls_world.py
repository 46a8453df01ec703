"""The walls world over ROS as robot software reads it: /map (latched), robot<N>/scan, the walls in the markers,
a map changed at run time, a bad map refused, and all of it in the recorder's bag.

A map drawn by hand for the test (a 3 m x 2 m room, its walls 0.15 m thick, and a wall across x = 0.6 m
with a 0.8 m gap), saved as map_saver saves it. The world runs one robot in realtime with no agent, so
the robot rests where it spawned, and the scan it publishes is checked against the wall in front of it,
at the pose its odometry reports.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray, Twist
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import LaserScan
from test_world_node import world_args
from visualization_msgs.msg import MarkerArray

from harness import Probe
from tdec_sim.core.maps import OccupancyMap, load_map, save_map
from tdec_sim.ros.plumbing import MAP_QOS, MARKER_QOS, SCAN_QOS, STATE_QOS

RESOLUTION = 0.05
WALL = 3  # cells: 0.15 m


def room(width_m: float = 3.0, height_m: float = 2.0, inner_wall: bool = True) -> OccupancyMap:
    """A walled room; with ``inner_wall`` a wall across x = 0.6 m (3 cells) with a gap at the top."""
    w, h = round(width_m / RESOLUTION), round(height_m / RESOLUTION)
    cells = np.zeros((h, w), np.int8)
    cells[:WALL, :] = cells[-WALL:, :] = 100
    cells[:, :WALL] = cells[:, -WALL:] = 100
    if inner_wall:
        x = round((0.6 + width_m / 2) / RESOLUTION)
        cells[: h - round(0.8 / RESOLUTION), x:x + WALL] = 100
    return OccupancyMap(cells, RESOLUTION, (-width_m / 2, -height_m / 2, 0.0))


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    yield p
    p.close()


def _set_parameter(probe: Probe, name: str, value: str):
    client = probe.node.create_client(SetParameters, "/world/set_parameters")
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=ParameterValue(
        type=ParameterType.PARAMETER_STRING, string_value=value))])
    return probe.call(client, request).results[0]


def test_the_walls_world_serves_its_map_scans_and_walls_and_takes_a_new_map_only_if_usable(
        processes, probe, tmp_path: Path):
    first, second = tmp_path / "room.yaml", tmp_path / "open.yaml"
    save_map(room(), first)
    save_map(room(inner_wall=False), second)
    odom = probe.collect(Odometry, "/robot1/odom", STATE_QOS)
    scans = probe.collect(LaserScan, "/robot1/scan", SCAN_QOS)
    markers = probe.collect(MarkerArray, "/world/markers", MARKER_QOS)
    bag = tmp_path / "bag"
    recorder = processes.ros2_run("tdec_policy", "record", "--ros-args", "-p", f"output:={bag}", name="recorder")
    world = processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation_realtime.yaml", scenario="obstacles", num_agents=1, rate=50.0, episode_length=40,
        map=str(first)))
    probe.spin_until(lambda: len(scans) >= 5 and len(odom) >= 5, 60, "the robot's scans and odometry")
    probe.spin_until(lambda: all(f"subscribed to {topic} " in processes.log_of(recorder)
                                 for topic in ("/map", "/robot1/scan")), 60, "the recorder to record /map and the scan")

    # /map is latched: this subscription, made after the world published it, still gets it, as drawn.
    maps = probe.collect(OccupancyGrid, "/map", MAP_QOS)
    probe.spin_until(lambda: len(maps) >= 1, 30, "the latched /map")
    drawn = load_map(first)
    grid = maps[-1]
    assert (grid.header.frame_id, grid.info.width, grid.info.height) == ("world", drawn.width, drawn.height)
    assert grid.info.resolution == pytest.approx(RESOLUTION)
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == pytest.approx(drawn.origin[:2])
    np.testing.assert_array_equal(np.array(grid.data, np.int8).reshape(drawn.height, drawn.width), room().cells)

    # The scan of the resting robot, at the pose its odometry gives, reads the walls around it.
    # The room's inner faces: x = +-1.35, y = +-0.85; the inner wall fills x in [0.6, 0.75] up to y = 0.2.
    side, top, wall_x, gap_y = 1.5 - WALL * RESOLUTION, 1.0 - WALL * RESOLUTION, (0.6, 0.6 + WALL * RESOLUTION), 0.2

    def clear_of_edges(p) -> bool:
        """A beam grazing an edge of the inner wall reads either side of it: such poses cannot be told."""
        return abs(p.y - gap_y) > RESOLUTION and all(abs(p.x - x) > RESOLUTION for x in wall_x)

    def readable_scan():
        """The latest scan taken at a pose its odometry gives and clear of the edges, or None."""
        poses = {(o.header.stamp.sec, o.header.stamp.nanosec): o.pose.pose.position for o in odom}
        for s in reversed(scans):
            p = poses.get((s.header.stamp.sec, s.header.stamp.nanosec))
            if p is not None and clear_of_edges(p):
                return s, p
        return None

    # Each 40-step episode places the robot anew, so one clear of the edges comes within a few episodes.
    probe.spin_until(lambda: readable_scan() is not None, 60, "a scan at a pose clear of the inner wall's edges")
    scan, pose = readable_scan()
    assert scan.header.frame_id == "robot1/base_scan" and len(scan.ranges) == 32
    assert (scan.angle_min, scan.range_max) == pytest.approx((-math.pi, 3.5))
    ranges = np.array(scan.ranges)
    beam = {name: round((angle - scan.angle_min) / scan.angle_increment) % 32
            for name, angle in (("east", 0.0), ("north", math.pi / 2), ("west", math.pi), ("south", -math.pi / 2))}
    below_gap = pose.y < gap_y
    above_wall = not below_gap and wall_x[0] < pose.x < wall_x[1]
    expected = {"north": top - pose.y, "south": pose.y - (gap_y if above_wall else -top),
                "east": (wall_x[0] if below_gap and pose.x < wall_x[0] else side) - pose.x,
                "west": pose.x - (wall_x[1] if below_gap and pose.x > wall_x[1] else -side)}
    for name, distance in expected.items():
        reading = ranges[beam[name]]
        if distance > 3.5:
            assert math.isinf(reading), f"{name}: nothing within range, read {reading}"
        else:
            assert abs(reading - distance) <= RESOLUTION, f"{name} beam read {reading:.3f} m, wall at {distance:.3f}"

    # The walls are in the markers, one box per merged wall rectangle.
    probe.spin_until(lambda: any(m.ns == "obstacles" for a in markers for m in a.markers), 30, "the wall markers")
    boxes = [m for m in markers[-1].markers if m.ns == "obstacles" and m.action == m.ADD]
    assert len(boxes) == len(drawn.wall_rectangles())

    # A map that cannot be used is refused in one line, and the world keeps serving its own.
    missing = _set_parameter(probe, "map", str(tmp_path / "missing.yaml"))
    assert not missing.successful and "refused, the world keeps its map" in missing.reason
    episodes_then = len(maps)
    # A usable one is taken from the next episode: its /map comes then (episodes are 40 steps at 50 Hz).
    assert _set_parameter(probe, "map", str(second)).successful
    probe.spin_until(lambda: len(maps) > episodes_then, 30, "the new map at the next episode")
    np.testing.assert_array_equal(np.array(maps[-1].data, np.int8), room(inner_wall=False).cells.ravel())
    assert "map:='" in processes.log_of(world) and "missing.yaml' refused" in processes.log_of(world)
    assert world.poll() is None, "a refused map must not stop the world"

    processes.stop(recorder)
    with Reader(bag) as reader:
        counts = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    assert counts["/map"][0] == "nav_msgs/msg/OccupancyGrid" and counts["/map"][1] >= 2
    assert counts["/robot1/scan"][0] == "sensor_msgs/msg/LaserScan" and counts["/robot1/scan"][1] >= 5


def test_a_world_given_a_map_it_cannot_use_refuses_to_start_in_one_line(processes, ros_domain, tmp_path: Path):
    world = processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation_realtime.yaml", scenario="obstacles", map=str(tmp_path / "nowhere.yaml")))
    assert world.wait(60) == 2
    lines = [line for line in processes.log_of(world).splitlines() if line.strip()]
    assert len(lines) == 1 and "nowhere.yaml" in lines[0], lines


@pytest.fixture(scope="module")
def walls_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A policy of the walls world (one short mappo run on the shipped warehouse: its actor acts, which is all the
    deploy test needs; what it learned does not matter)."""
    from tdec_policy.cli import main
    from tdec_sim.core.scenarios.obstacles import shipped_map

    out = tmp_path_factory.mktemp("walls") / "run"
    kwargs = json.dumps({"map": str(shipped_map("warehouse"))})
    assert main(["train", "--scenario", "obstacles", "--algo", "mappo", "--episodes", "2", "--out", str(out),
                 "--set", "ppo_sort_inputs=false", "--set", "ppo_rollout_steps=100", "--set", "eval_interval=0",
                 "--set", f"env_kwargs={kwargs}", "--progress", "false"]) == 0
    return out


class LaserStack:
    """A robot stack at wall time, as a TurtleBot's: four robots' odometry, the targets and map_server's /map at
    20 Hz, and robot 1's LDS (360 beams over a full turn, 3.5 m, its own frame) cast on the map."""

    def __init__(self, probe: Probe, occupancy: OccupancyMap, positions: np.ndarray, headings: np.ndarray,
                 targets: np.ndarray) -> None:
        from tdec_sim.core.scan import Scanner
        from tdec_sim.ros.world_msgs import occupancy_grid

        self.probe, self.positions, self.headings, self.targets = probe, positions, headings, targets
        self.lds = Scanner(occupancy, 360, 3.5)
        self.odom = {r: probe.node.create_publisher(Odometry, f"/robot{r}/odom", QoSProfile(depth=10))
                     for r in range(1, len(positions) + 1)}
        self.targets_pub = probe.node.create_publisher(PoseArray, "/targets", QoSProfile(depth=10))
        self.scan_pub = probe.node.create_publisher(LaserScan, "/robot1/scan", QoSProfile(depth=10))
        map_pub = probe.node.create_publisher(OccupancyGrid, "/map", MAP_QOS)
        self.stamp = probe.node.get_clock().now().to_msg()
        map_pub.publish(occupancy_grid(occupancy, self.stamp))
        self.scan = self.lds.scan(positions, 0.15, headings)
        probe.node.create_timer(0.05, self.publish)

    def publish(self) -> None:
        stamp = self.probe.node.get_clock().now().to_msg()
        for r, pub in self.odom.items():
            msg = Odometry()
            msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, "world", f"robot{r}/base_link"
            msg.pose.pose.position.x, msg.pose.pose.position.y = (float(v) for v in self.positions[r - 1])
            yaw = float(self.headings[r - 1])
            msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            pub.publish(msg)
        targets = PoseArray()
        targets.header.stamp, targets.header.frame_id = stamp, "world"
        for x, y in self.targets:
            pose = Pose()
            pose.position.x, pose.position.y, pose.orientation.w = float(x), float(y), 1.0
            targets.poses.append(pose)
        self.targets_pub.publish(targets)
        self.scan_pub.publish(self.scan_message(stamp))

    def scan_message(self, stamp=None) -> LaserScan:
        scan = LaserScan()
        if stamp is not None:
            scan.header.stamp = stamp
        scan.header.frame_id = "robot1/base_scan"
        scan.angle_min, scan.angle_increment = self.lds.angle_min, self.lds.angle_increment
        scan.angle_max, scan.range_min, scan.range_max = self.lds.angle_max, 0.12, 3.5
        scan.ranges = np.where(self.scan.hit[0], self.scan.ranges[0], math.inf).astype(np.float32).tolist()
        return scan


def test_the_deploy_node_drives_a_robot_of_the_walls_world_from_its_own_laser(processes, probe,
                                                                              walls_checkpoint: Path):
    """No tdec message: the map, four robots' odometry, the targets and robot 1's 360-beam LaserScan in, robot 1's
    cmd_vel out, equal to the policy's action on the observation MapObserver builds from the same messages."""
    from tdec_policy.core.entity_nets import load_team_actor
    from tdec_sim.core.scenarios import make_env
    from tdec_sim.core.scenarios.obstacles import MapObserver, shipped_map
    from tdec_sim.ros.world_msgs import occupancy_grid, occupancy_map

    env = make_env("obstacles", map=str(shipped_map("warehouse")), num_agents=4)
    env.reset(seed=7)
    snap = env.snapshot()
    stack = LaserStack(probe, env.world.occupancy, snap.robot_positions, snap.robot_headings, snap.target_positions)
    twists = probe.collect(Twist, "/robot1/cmd_vel", QoSProfile(depth=10))
    deploy = processes.ros2_run("tdec_policy", "deploy", "--id", "1", "--ros-args", "-p",
                                f"checkpoint:={walls_checkpoint}", name="deploy1")
    probe.spin_until(lambda: any(t.linear.x or t.linear.y for t in twists), 60, "robot 1's first command")

    observer = MapObserver(env.robot_radius, env.num_beams, env.scan_range, env.nearest_targets, env.nearest_peers)
    observer.set_map(occupancy_map(occupancy_grid(env.world.occupancy, stack.stamp)))  # as the node reads /map
    scan = stack.scan_message()  # as the node reads it: its float32 fields arrive rounded to float32
    angle_min, increment, range_min, range_max = (float(np.float32(v)) for v in (
        scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max))
    obs = observer.observe(0, snap.robot_positions, np.zeros((4, 2)), snap.robot_headings, snap.target_positions,
                           np.asarray(scan.ranges, np.float32), angle_min, increment, range_min, range_max)
    action = load_team_actor(walls_checkpoint, robot_id=1).act(obs)
    expected = env.dynamics.velocity_after(np.zeros(2), action)
    last = twists[-1]
    np.testing.assert_allclose([last.linear.x, last.linear.y], expected, rtol=1e-5, atol=1e-6)
    assert "deploying robot 1 of 4 (mappo on obstacles" in processes.log_of(deploy)
