"""The `deploy` node: a trained actor driving one robot of a stack that speaks standard messages.

``ros2 run tdec_policy deploy --id N --ros-args -p checkpoint:=runs/nav`` (add ``-r __ns:=/fleet1``
for a fleet namespace: the node lives in ``<fleet>/robot<N>`` like the agent). No tdec message is
involved:

- in: ``<fleet>/robot<j>/odom`` (``nav_msgs/Odometry``) of this robot and of every peer j, and
  ``<fleet>/targets`` (``geometry_msgs/PoseArray``, the targets T_1..T_M in the order of the tasks the
  policy was trained on); all positions in one common frame (the world publishes them in ``world``),
  each odometry's twist in its child (base_link) frame as REP 105 says; for a policy of the walls world
  (``obstacles``) also ``<fleet>/map`` (``nav_msgs/OccupancyGrid``, latched, as map_server serves it) and
  this robot's ``robot<N>/scan`` (``sensor_msgs/LaserScan`` of any beam count, from its laser driver or
  the world), from which ``tdec_sim.core.scenarios.obstacles.MapObserver`` builds the world's observation;
- out: ``robot<N>/cmd_vel`` (``geometry_msgs/Twist``): with ``drive:=holonomic`` (default) a
  holonomic velocity in base_link axes (``linear.x``, ``linear.y``); with ``drive:=differential`` a
  unicycle command, ``linear.x`` forward and ``angular.z`` (``linear.y`` zero).

At ``rate`` Hz of the node's clock (simulated time under ``use_sim_time``) it builds the observation
the world builds (``tdec_sim.core.scenarios.navigation.navigation_observations``: own position and
velocity, T_k - A_i, the targets' velocities for a simulation C policy, A_j - A_i), runs the
checkpoint's actor on it, and turns the force action a into the velocity the robot would have after
one step of the world it was trained in (``HolonomicDynamics.velocity_after``: v' = (1 - damping) v
+ B a; B = 0.45 m/s with the paper's values). Holonomic: that velocity is the cmd_vel; the world
tracks it with exactly the inverse map, so a deployed policy drives the simulated robot as it did in
training. Differential: ``tdec_sim.core.dynamics.unicycle_command`` (the law the differential
scenarios apply to the same action headless) turns it into (v, omega) from the robot's odometry
heading: forward speed |v'| cos(heading error), zero when facing more than 90 degrees away (no
reverse), omega = ``heading_gain`` x heading error, both clipped to ``max_linear_speed`` and
``max_angular_speed``.

Target velocities (simulation C policies): ``tdec_sim.core.target_velocity`` estimates them by finite
differences over the stamps of successive PoseArrays. A PoseArray with the last one's stamp, an
older one, or one older than ``targets_timeout`` on arrival is rejected (logged, counted in the
status line): the robot keeps the last accepted targets and velocity estimate. A target faster than
``max_target_speed`` between two arrays jumped (a new episode): its position is taken, its velocity
keeps the last estimate. A stamp more than max(targets_timeout, 1 s) before the last accepted one is a
restarted simulation (a reset of its time): the estimate starts again. Until two arrays have arrived
the velocities are unknown and the robot waits.

``backend:=onnxruntime`` runs an ONNX file written by ``tdec export`` (its sidecar gives the scenario) through
onnxruntime, as a robot's own stack would; the default ``numpy`` runs the checkpoint's bit-identical numpy forward.

It stops its robot -- publishes a zero Twist at every tick -- while its own or a peer's odometry is
older than ``odom_timeout``, the targets are older than ``targets_timeout`` (0: never, for targets
published once and latched), an input is missing, or the frames disagree; age is the node's clock
minus the message stamp, so a stack on wall time must stamp in wall time and a simulator's nodes
run with ``use_sim_time``. It also sends a zero Twist when it shuts down.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
from geometry_msgs.msg import PoseArray, Twist, Vector3
from nav_msgs.msg import OccupancyGrid, Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.time import Time
from sensor_msgs.msg import LaserScan

from tdec_policy.core.checkpoint import load_checkpoint
from tdec_policy.core.entity_nets import is_entity_actor, load_team_actor
from tdec_policy.core.export import OnnxActor
from tdec_policy.core.rollout import env_factory
from tdec_policy.ros.agent_node import parse_robot_id
from tdec_sim.core.dynamics import DRIVES, UnicycleLimits, unicycle_command
from tdec_sim.core.maps import MapError
from tdec_sim.core.scenarios.navigation import navigation_observations
from tdec_sim.core.scenarios.obstacles import MapObserver
from tdec_sim.core.target_velocity import REJECTIONS, TargetVelocityEstimator
from tdec_sim.ros.plumbing import (
    INPUT_QOS,
    MAP,
    MAP_QOS,
    TARGETS,
    OneOf,
    Param,
    Range,
    RateLimitedLog,
    StartupError,
    create_node_or_exit,
    declare_parameters,
    exit_on_help,
    fleet_topic,
    init,
    peer_topic,
    robot_node_args,
    run_node,
    wall_timer,
)
from tdec_sim.ros.world_msgs import occupancy_map

BACKENDS = ("numpy", "onnxruntime")
PARAMETERS: dict[str, Param | tuple[object, str]] = {
    "robot_id": (1, "this robot's id, 1..N (`--id N` sets it); the node lives in <namespace>/robot<id>"),
    "num_agents": Param(0, "robots in the team (0: the checkpoint's); a model of eppo or eppo_tdec drives a team of "
                           "any size, every other model only its own", Range(0, 64)),
    "num_targets": Param(0, "targets (0: as many as the checkpoint's world has for the team)", Range(0, 64)),
    "checkpoint": ("", "tdec checkpoint (file or run directory) of a navigation or dynamic_targets policy, or with "
                       "backend:=onnxruntime its `tdec export` ONNX file; required"),
    "backend": Param("numpy", "how the actor runs: numpy (the checkpoint's bit-identical forward) or onnxruntime "
                              "(an ONNX file from `tdec export`, as a robot's own stack runs it)", OneOf(BACKENDS)),
    "rate": (0.0, "actions per second on the node's clock; 0: one per step of the trained world (10 Hz)"),
    "odom_timeout": (0.5, "seconds after which this robot's or a peer's odometry is too old: the robot stops"),
    "targets_timeout": (1.0, "seconds after which the targets are too old (0: never, for latched targets)"),
    "status_period": (10.0, "seconds of wall time between status log lines; 0 disables them"),
    "drive": Param("holonomic", "the robot's drive: holonomic (cmd_vel linear.x, linear.y) or differential "
                                "(cmd_vel linear.x, angular.z, steered by the unicycle law)", OneOf(DRIVES)),
    "max_linear_speed": Param(UnicycleLimits.max_linear_speed, "differential: forward speed limit in m/s",
                              Range(0, above=True)),
    "max_angular_speed": Param(UnicycleLimits.max_angular_speed, "differential: turn rate limit in rad/s",
                               Range(0, above=True)),
    "heading_gain": Param(UnicycleLimits.heading_gain, "differential: turn rate per radian of heading error, in 1/s",
                          Range(0, above=True)),
    "max_target_speed": Param(5.0, "m/s: a target faster than this between two PoseArrays jumped (no velocity "
                                   "estimate from that pair)", Range(0, above=True)),
}
# The layouts deploy can rebuild from Odometry and a PoseArray (target velocities by finite differences), and the
# walls world's, which also needs the map and the robot's own LaserScan.
DEPLOYABLE_LAYOUTS = (
    ["own_position", "own_velocity", "target_relative_positions", "other_robot_relative_positions"],
    ["own_position", "own_velocity", "target_relative_positions", "target_velocities",
     "other_robot_relative_positions"],
)
WALLS_LAYOUT = ["scan", "own_velocity", "own_heading", "nearest_targets", "nearest_peers"]


def yaw_of(msg: Odometry) -> float:
    q = msg.pose.pose.orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def rotate(vector: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * vector[0] - s * vector[1], s * vector[0] + c * vector[1]])


class DeployNode(Node):
    """Odometry and targets in, cmd_vel out, at a fixed rate; stops on stale input."""

    def __init__(self, robot_id: int | None = None) -> None:
        overrides = [] if robot_id is None else [Parameter("robot_id", value=robot_id)]
        super().__init__("deploy", namespace=f"/robot{robot_id or 1}", parameter_overrides=overrides)
        p = declare_parameters(self, PARAMETERS)
        self.robot_id: int = p["robot_id"]
        if not p["checkpoint"]:
            raise StartupError("deploy: parameter checkpoint is required: a tdec run directory or checkpoint.pt")
        try:  # a checkpoint deploy cannot drive a robot with: one line, exit 2 (create_node_or_exit)
            if p["backend"] == "onnxruntime":
                self.actor = OnnxActor(p["checkpoint"], self.robot_id)
                cfg, algo = self.actor.info["scenario_settings"], self.actor.info["algo"]
                any_team = False
            elif str(p["checkpoint"]).endswith(".onnx"):
                raise ValueError("an ONNX export runs with -p backend:=onnxruntime")
            else:
                checkpoint = load_checkpoint(p["checkpoint"])
                meta = checkpoint["meta"]
                cfg, algo = meta["train_config"], meta["algo"]
                any_team = bool(checkpoint.get("actors")) and is_entity_actor(checkpoint["actors"][0])
            team = {"num_agents": p["num_agents"]} if p["num_agents"] else {}
            if p["num_targets"]:
                team["num_targets"] = p["num_targets"]
            if team and not (p["backend"] == "numpy" and any_team):
                raise ValueError(f"a {algo} model drives the team it was trained with: leave num_agents and "
                                 "num_targets at 0 (eppo and eppo_tdec models drive any team)")
            extra = {**json.loads(cfg.get("env_kwargs") or "{}"), **team}
            env = env_factory(cfg["scenario"], cfg.get("env", ""), team.get("num_agents", cfg.get("num_agents", 0)),
                              cfg.get("max_steps", 0), json.dumps(extra))()
            layout = [name for name, _ in env.observation_layout()]
            if layout not in (*DEPLOYABLE_LAYOUTS, WALLS_LAYOUT) or getattr(env, "dynamics", None) is None:
                raise ValueError(f"a {cfg['scenario']} policy observes {layout}; deploy rebuilds "
                                 f"{' or '.join(map(str, DEPLOYABLE_LAYOUTS))} from Odometry and a PoseArray, and "
                                 f"{WALLS_LAYOUT} with the map and a LaserScan (navigation, dynamic_targets and "
                                 "obstacles policies)")
            if not 1 <= self.robot_id <= env.num_robots:
                raise ValueError(f"robot_id {self.robot_id} out of range 1..{env.num_robots} of the team")
            if p["backend"] == "numpy":
                self.actor = load_team_actor(p["checkpoint"], env.observation_layout() if any_team else None,
                                             robot_id=self.robot_id)
        except (OSError, ValueError, KeyError, ImportError) as err:
            raise StartupError(f"deploy: parameter checkpoint:={p['checkpoint']!r}: {err}") from None
        self.observes_target_velocities = "target_velocities" in layout
        self.walls = layout == WALLS_LAYOUT
        self.observer = (MapObserver(env.robot_radius, env.num_beams, env.scan_range, env.nearest_targets,
                                     env.nearest_peers) if self.walls else None)
        self.dynamics = env.dynamics
        self.differential = p["drive"] == "differential"
        self.unicycle_limits = UnicycleLimits(p["max_linear_speed"], p["max_angular_speed"], p["heading_gain"])
        self.num_robots, self.num_targets = env.num_robots, env.num_targets
        self.rate: float = p["rate"] or 1.0 / self.dynamics.dt
        self.odom_timeout: float = p["odom_timeout"]
        self.targets_timeout: float = p["targets_timeout"]
        self.log = RateLimitedLog(self)
        self.counts = {"commands": 0, "stops": 0}
        self.target_stream = TargetVelocityEstimator(p["max_target_speed"], self.targets_timeout,
                                                     restart_gap=max(self.targets_timeout, 1.0))
        self.last_stop = ("", "")  # (kind, reason) of the current stop

        ns = self.get_namespace()
        self.odom: dict[int, Odometry] = {}
        for j in range(1, self.num_robots + 1):
            self.create_subscription(Odometry, peer_topic(ns, self.robot_id, j, "odom"),
                                     lambda msg, j=j: self.odom.__setitem__(j, msg), INPUT_QOS)
        self.targets: PoseArray | None = None
        self.create_subscription(PoseArray, fleet_topic(ns, self.robot_id, TARGETS), self._on_targets, INPUT_QOS)
        self.scan: LaserScan | None = None
        self.map_frame: str | None = None
        if self.walls:
            self.create_subscription(OccupancyGrid, fleet_topic(ns, self.robot_id, MAP), self._on_map, MAP_QOS)
            self.create_subscription(LaserScan, "scan", lambda msg: setattr(self, "scan", msg), INPUT_QOS)
        self.cmd_pub = self.create_publisher(Twist, "cmd_vel", QoSProfile(depth=10))
        self.create_timer(1.0 / self.rate, self._tick)  # the node's clock: simulated time under use_sim_time
        if p["status_period"] > 0:
            wall_timer(self, p["status_period"], self._log_status)
        self.get_logger().info(
            f"deploying robot {self.robot_id} of {self.num_robots} ({algo} on {cfg['scenario']}, "
            f"{self.num_targets} targets, {p['drive']} drive) at {self.rate:g} Hz from {p['checkpoint']} "
            f"({p['backend']})")

    def _on_map(self, msg: OccupancyGrid) -> None:
        """A new map (map_server's, or the world's at an episode's new random map): free space is made from it once;
        one the robot cannot use is refused in one line and the node keeps the map it had."""
        try:
            self.observer.set_map(occupancy_map(msg))
        except MapError as err:
            self.log.warn("map", f"refused the map on {MAP}: {err}; keeping "
                                 f"{'none' if self.map_frame is None else 'the one it had'}")
            return
        self.map_frame = msg.header.frame_id

    def _on_targets(self, msg: PoseArray) -> None:
        """Take a target array unless its stamp is a duplicate, older than the last, or stale (then log why)."""
        positions = np.array([[pose.position.x, pose.position.y] for pose in msg.poses]).reshape(-1, 2)
        stamp = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        verdict = self.target_stream.update(stamp, positions, self.get_clock().now().nanoseconds * 1e-9)
        if verdict in REJECTIONS:
            last = self.target_stream.stamp
            self.log.warn(f"targets-{verdict}", f"rejected a {verdict} PoseArray (stamp {stamp:.3f} s, last accepted "
                          f"{'none' if last is None else f'{last:.3f} s'}): keeping the last targets and velocity "
                          f"estimate; {self._target_counts()}")
            return
        self.targets = msg

    def _target_counts(self) -> dict[str, int]:
        return {k: n for k, n in self.target_stream.counts.items() if k != "accepted"}

    def _stale(self) -> tuple[str, str]:
        """What is wrong and why the robot must stop now (("", "") when every input is fresh and consistent)."""
        now = self.get_clock().now()

        def age(msg) -> float:
            return (now - Time.from_msg(msg.header.stamp, clock_type=now.clock_type)).nanoseconds * 1e-9

        missing = [f"robot{j}/odom" for j in range(1, self.num_robots + 1) if j not in self.odom]
        if self.targets is None:
            missing.append("targets")
        if self.walls and self.map_frame is None:
            missing.append("map")
        if self.walls and self.scan is None:
            missing.append(f"robot{self.robot_id}/scan")
        if missing:
            return "missing", f"no {', '.join(missing)} yet"
        for j, msg in sorted(self.odom.items()):
            if abs(age(msg)) > self.odom_timeout:
                return f"odom{j}", f"robot{j}/odom is {age(msg):.2f} s old (odom_timeout {self.odom_timeout} s)"
        if self.walls and abs(age(self.scan)) > self.odom_timeout:
            return "scan", (f"robot{self.robot_id}/scan is {age(self.scan):.2f} s old "
                            f"(odom_timeout {self.odom_timeout} s)")
        if self.targets_timeout > 0 and abs(age(self.targets)) > self.targets_timeout:
            return "targets", (f"the targets are {age(self.targets):.2f} s old "
                               f"(targets_timeout {self.targets_timeout} s)")
        frames = ({msg.header.frame_id for msg in self.odom.values()} | {self.targets.header.frame_id}
                  | ({self.map_frame} if self.walls else set()))
        if len(frames) > 1:
            return "frames", f"odometry, targets (and the map) must share one frame, got {sorted(frames)}"
        if len(self.targets.poses) != self.num_targets:
            return "count", f"{len(self.targets.poses)} targets, the policy was trained on {self.num_targets}"
        if self.observes_target_velocities and self.target_stream.velocities is None:
            return "velocities", "no target velocity estimate yet (it needs two successive PoseArrays)"
        return "", ""

    def _tick(self) -> None:
        kind, reason = self._stale()
        if kind:
            self.stop(reason, kind)
            return
        ids = range(1, self.num_robots + 1)
        positions = np.array([[self.odom[j].pose.pose.position.x, self.odom[j].pose.pose.position.y] for j in ids])
        velocities = np.array([rotate(np.array([self.odom[j].twist.twist.linear.x, self.odom[j].twist.twist.linear.y]),
                                      yaw_of(self.odom[j])) for j in ids])  # base_link -> common frame
        targets = np.array([[pose.position.x, pose.position.y] for pose in self.targets.poses])
        target_velocities = self.target_stream.velocities if self.observes_target_velocities else None
        i = self.robot_id - 1
        headings = np.array([yaw_of(self.odom[j]) for j in ids])
        if self.walls:
            scan = self.scan
            try:
                obs = self.observer.observe(i, positions, velocities, headings, targets, np.asarray(scan.ranges),
                                            scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max)
            except MapError as err:  # a target the robots cannot reach on this map
                self.stop(str(err), "unreachable")
                return
        else:
            obs = navigation_observations(positions, velocities, targets, target_velocities)[i]
        command = self.dynamics.velocity_after(velocities[i], self.actor.act(obs))
        heading = headings[i]
        if self.differential:
            linear, angular = unicycle_command(command, np.array([heading]), self.unicycle_limits)
            twist = Twist(linear=Vector3(x=float(linear[0])), angular=Vector3(z=float(angular[0])))
        else:
            vx, vy = rotate(command, -heading)  # back into this robot's base_link axes
            twist = Twist(linear=Vector3(x=float(vx), y=float(vy)))
        self.cmd_pub.publish(twist)
        self.counts["commands"] += 1
        self.last_stop = ("", "")

    def stop(self, reason: str = "shutting down", kind: str = "shutdown") -> None:
        """A zero Twist: the robot stops (the world's damping, or the base's own controller)."""
        self.cmd_pub.publish(Twist())
        if reason == "shutting down":
            self.cmd_pub.wait_for_all_acked(Duration(seconds=1.0))
            self._log_status()
        self.counts["stops"] += 1
        if kind != self.last_stop[0]:  # once per cause, then at most every 2 s
            self.log.warn(f"stop-{kind}", f"stopping robot {self.robot_id}: {reason}")
        self.last_stop = (kind, reason)

    def _log_status(self) -> None:
        self.get_logger().info(f"{self.counts}, target arrays (estimator): {self._target_counts()}"
                               + (f", stopped: {self.last_stop[1]}" if self.last_stop[0] else ""))


def main(args: list[str] | None = None) -> None:
    argv = sys.argv if args is None else args
    exit_on_help(argv, __doc__, PARAMETERS)
    robot_id = parse_robot_id(argv)
    init(robot_node_args(argv, robot_id or 1))
    node = create_node_or_exit(lambda: DeployNode(robot_id))
    run_node(node, before_exit=node.stop)


if __name__ == "__main__":
    main()
