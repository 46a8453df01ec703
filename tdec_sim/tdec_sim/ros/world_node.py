"""The `world` node: serves a tdec scenario over ROS 2 (`ros2 run tdec_sim world`).

A thin adapter: the scenario (physics, observations, reward decomposition) is the ROS-free
``tdec_sim.core.scenarios`` environment; the ``ActionGate`` decides which actions count. This node
only moves their inputs and outputs over topics, services and ``/clock``.

Modes:
- ``lockstep``: step t is simulated once every robot's action for step t has arrived; after
  ``action_timeout`` seconds the missing robots get a zero action (counted and logged). Runs as
  fast as the agents answer and is reproducible.
- ``realtime``: steps at ``rate`` Hz on each robot's latest command; a robot whose commands stop for
  longer than ``watchdog_timeout`` seconds gets a zero action until they resume. A command is an
  ``Action`` or, for teleop and other stacks, a ``geometry_msgs/Twist`` on ``robot<i>/cmd_vel``
  (whichever came last). With ``drive:=holonomic`` (the default, the paper's robots) it is a
  holonomic velocity in the robot's base_link axes (the world's axes: robots never rotate; angular
  is ignored), tracked with the force that reaches it in one step, clipped to the force limit
  (``tdec_sim.core.dynamics``). With ``drive:=differential`` every robot is a unicycle: cmd_vel is
  read as ``linear.x`` (forward speed) and ``angular.z`` (turn rate), ``linear.y`` is ignored, both
  clipped to ``max_linear_speed`` and ``max_angular_speed``, and held for the step; Actions go
  through the unicycle law of ``tdec_sim.core.dynamics.unicycle_command``. Odometry then carries
  each robot's heading (``tdec_sim.ros.frames``).

The world is the ``/clock`` source (its simulated time), so it never runs on ``use_sim_time``: given
at start-up the parameter is ignored with a warning, and ``ros2 param set`` refuses it.

It is a managed (lifecycle) node that, with ``autostart`` (default true), configures and activates
itself: ``ros2 run`` starts stepping at once, ``autostart:=false`` waits for a lifecycle manager.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseArray, Twist
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from std_msgs.msg import UInt64
from visualization_msgs.msg import MarkerArray

from tdec_msgs.msg import Action, EpisodeStats, Observation, RewardVector, SimulationResult, WorldStatus
from tdec_msgs.srv import ResetSimulation, StepSimulation
from tdec_sim.core.action_gate import ACCEPTED, CLIPPED, ActionGate
from tdec_sim.core.dynamics import DRIVES, UnicycleLimits
from tdec_sim.core.maps import MapError
from tdec_sim.core.scenarios import SCENARIOS, make_env
from tdec_sim.core.scenarios.base import COLLISIONS_KEY, REWARD_VECTOR_KEY, SUCCESS_KEY, agent_name
from tdec_sim.core.stepping import CommandWatchdog, FlowControl, StepDeadline, WorldState
from tdec_sim.ros.frames import TfBroadcaster, odometry
from tdec_sim.ros.managed import ManagedNode
from tdec_sim.ros.plumbing import (
    CLOCK,
    EPISODE_STATS,
    GRANT_QOS,
    INPUT_QOS,
    MAP,
    MAP_QOS,
    MARKER_QOS,
    MARKERS,
    MAX_TRAINER_LAG,
    PROGRESS_QOS,
    RESET_SERVICE,
    SCAN_QOS,
    STATE_QOS,
    STATS_QOS,
    STATUS_QOS,
    STEP_SERVICE,
    TARGETS,
    TARGETS_QOS,
    TRAINER_GRANT,
    TRAINER_PROGRESS,
    TRAINING_QOS,
    WORLD_FRAME,
    WORLD_STATUS,
    OneOf,
    Param,
    PublishGuard,
    Range,
    RateLimitedLog,
    StartupError,
    as_numpy,
    base_link,
    create_node_or_exit,
    declare_parameters,
    exit_on_help,
    init,
    robot_topic,
    run_node,
    to_field,
    wall_timer,
)
from tdec_sim.ros.world_msgs import laser_scan, occupancy_grid, target_poses, world_markers

# World parameters that are scenario constructor arguments (world name -> scenario name).
SCENARIO_KWARGS = {"num_agents": "num_agents", "episode_length": "max_steps", "physics_dt": "dt",
                   "substeps": "substeps", "half_extent": "half_extent", "target_speed": "target_speed", "map": "map"}
# Given to the scenario only with drive:=differential (the holonomic default takes none of them).
DIFFERENTIAL_KWARGS = ("drive", "max_linear_speed", "max_angular_speed", "heading_gain")
MAX_SERVICE_STEPS = 100_000  # one /world/step call; more would block the node for minutes

SHAPES = "the scenario, its robots and topics are built from it at start"
START = "it only matters when lockstep starts"
NONNEG = Range(0)
PARAMETERS: dict[str, Param] = {
    "scenario": Param("navigation", "navigation (sim B), dynamic_targets (sim C), treasure_hunt (sim A) or obstacles "
                                    "(walls from a map, a LaserScan per robot)",
                      OneOf(tuple(SCENARIOS)), fixed=SHAPES),
    # declared after `scenario`, whose robot count is its default (3 navigation, 4 dynamic_targets, 2 grid)
    "num_agents": Param(0, "number of robots N, ids 1..N (default: the scenario's)", Range(1, 64), fixed=SHAPES),
    "seed": Param(0, "seed of the first reset; later episodes continue the world's random stream", NONNEG,
                  fixed="it seeds the first reset only (reseed with the world/reset service)"),
    "seed_each_episode": Param(False, "reset episode j with seed + j instead (tdec eval's episodes: seed 20000000)",
                               fixed="it fixes the episodes' seeds from the start"),
    "episode_length": Param(0, "steps per episode; 0 keeps the scenario's paper value (50, or 20 for the grid)",
                            NONNEG, fixed=SHAPES),
    "physics_dt": Param(0.0, "seconds of simulated time per step; 0 keeps the scenario default (0.1)", NONNEG,
                        fixed=SHAPES),
    "substeps": Param(0, "physics substeps per step; 0 keeps the scenario default", NONNEG, fixed=SHAPES),
    "half_extent": Param(0.0, "continuous worlds: walls at +-half_extent metres; 0 keeps the default (1.0)", NONNEG,
                         fixed=SHAPES),
    "map": Param("", "obstacles: a map in map_server's format (its YAML, e.g. share/tdec_sim/maps/warehouse.yaml); "
                     "empty: a random map each episode, drawn from its seed. Set at run time, it applies from the next "
                     "episode; a map that cannot be used is refused and the world keeps its own", runtime=True),
    "target_speed": Param(0.0, "dynamic_targets: target speed in m/s; 0 keeps the default", NONNEG, fixed=SHAPES),
    "drive": Param("holonomic", "continuous worlds: holonomic (the paper's robots; cmd_vel linear.x, linear.y) or "
                                "differential (unicycles; cmd_vel linear.x, angular.z; heading in odometry)",
                   OneOf(DRIVES), fixed=SHAPES),
    "max_linear_speed": Param(UnicycleLimits.max_linear_speed, "differential: forward speed limit in m/s",
                              Range(0, above=True), fixed=SHAPES),
    "max_angular_speed": Param(UnicycleLimits.max_angular_speed, "differential: turn rate limit in rad/s",
                               Range(0, above=True), fixed=SHAPES),
    "heading_gain": Param(UnicycleLimits.heading_gain, "differential: turn rate per radian of heading error of "
                          "an Action (the unicycle law), in 1/s", Range(0, above=True), fixed=SHAPES),
    "mode": Param("lockstep", "lockstep (step when every action arrived) or realtime (fixed rate)",
                  OneOf(("lockstep", "realtime")), fixed="the action rules and timers follow the mode"),
    "rate": Param(10.0, "realtime: steps per second", Range(0, 10_000, above=True), runtime=True),
    "action_timeout": Param(1.0, "lockstep: seconds to wait for all actions before zero-filling the missing",
                            Range(0, 3600, above=True), runtime=True),
    "first_action_timeout": Param(30.0, "lockstep: the same for the very first step, while agents load their "
                                        "policies", Range(0, 3600, above=True), runtime=True),
    "watchdog_timeout": Param(0.5, "realtime: seconds without actions after which a robot's command is zeroed "
                                   "(older actions are stale)", Range(0, 3600, above=True), runtime=True),
    "wait_for_agents": Param(True, "lockstep: start only when every robot's action topic has a publisher",
                             fixed=START),
    "min_observation_subscribers": Param(1, "lockstep: start when each observation topic has this many subscribers",
                                         NONNEG, fixed=START),
    "min_reward_subscribers": Param(0, "lockstep: start when each reward topic has this many (trainer, recorder)",
                                    NONNEG, fixed=START),
    "min_stats_subscribers": Param(0, "lockstep: start when world/episode_stats has this many (monitors, recorder)",
                                   NONNEG, fixed=START),
    "max_trainer_lag": Param(200, "lockstep: while a trainer is on the graph, hold the next step while it is more "
                                  "than this many steps behind, and once it has taken the steps an on-policy trainer "
                                  "granted (trainer/steps_granted; 0: never wait for it, and a slow trainer then "
                                  "loses data)",
                             Range(0, MAX_TRAINER_LAG), runtime=True),
    "max_episodes": Param(0, "stop and exit after this many episodes; 0 runs until shut down", NONNEG,
                          runtime=True),
    "odom_period": Param(0.0, "seconds of wall time between odometry messages; 0 publishes every step", NONNEG,
                         runtime=True),
    "marker_period": Param(0.1, "seconds of wall time between MarkerArray updates; 0 disables markers", NONNEG,
                           runtime=True),
}


@dataclass
class EpisodeTally:
    """Running sums for the episode's EpisodeStats message."""

    task_returns: np.ndarray
    collisions: int = 0
    missing_actions: int = 0
    rejected_actions: int = 0


def _stamp(sim_seconds: float) -> Time:
    nanos = round(sim_seconds * 1e9)
    return Time(sec=nanos // 1_000_000_000, nanosec=nanos % 1_000_000_000)


class WorldNode(ManagedNode):
    """Steps a scenario and publishes, per robot, odometry, observation and reward vector.

    A managed node (``tdec_sim.ros.managed``): parameters are declared and checked at construction,
    configure builds the scenario and every topic and service, activate starts stepping (lockstep:
    waiting for the graph), deactivate pauses in the middle of the episode, which activate resumes.
    """

    def __init__(self) -> None:
        super().__init__("world")
        self._refuse_sim_time()
        scenario = declare_parameters(self, {"scenario": PARAMETERS["scenario"]})["scenario"]
        rest = {name: row for name, row in PARAMETERS.items() if name != "scenario"}
        p = {"scenario": scenario, **declare_parameters(
            self, rest, on_change=self._on_parameter, defaults={"num_agents": len(make_env(scenario).possible_agents)})}
        try:  # the scenario refuses what it does not take; say so before the node starts
            make_env(scenario, **self._scenario_kwargs(p))
        except ValueError as err:
            raise StartupError(f"world: scenario {scenario} refuses these parameters: {err}") from None
        self.env = None
        self.add_on_set_parameters_callback(self._on_map_change)
        self.mode: str = p["mode"]
        self.max_episodes: int = p["max_episodes"]
        self.action_timeout: float = p["action_timeout"]
        self.first_action_timeout: float = p["first_action_timeout"]
        self.steps_done = 0
        self.watchdog = CommandWatchdog(p["watchdog_timeout"])
        self.wait_for_agents: bool = p["wait_for_agents"]
        self.min_obs_subscribers: int = p["min_observation_subscribers"]
        self.min_reward_subscribers: int = p["min_reward_subscribers"]
        self.min_stats_subscribers: int = p["min_stats_subscribers"]
        self.flow = FlowControl(p["max_trainer_lag"])
        self.held_by: str | None = None
        self.last_stepped: tuple[int, int] = (-1, -1)  # (episode, step) of the newest step simulated
        self.rate: float = p["rate"]
        self.marker_period: float = p["marker_period"]
        self.odom_period: float = p["odom_period"]
        self.params = p
        self._state = WorldState.WAITING
        self.status_pub = None
        self.log = RateLimitedLog(self)
        self.guard = PublishGuard(self.log)
        self.running_timers: list = []  # while active
        self.tick_timer = self.timeout_timer = None
        self.gate: ActionGate | None = None

    @property
    def state(self) -> WorldState:
        return self._state

    @state.setter
    def state(self, value: WorldState) -> None:
        """Every change of state goes out on world/status (what a test or monitor waits on, never a silence)."""
        changed = value is not self._state or (value is WorldState.HELD) != (self.held_by is not None)
        self._state = value
        if value is not WorldState.HELD:
            self.held_by = None
        if changed:
            self._publish_status()

    @staticmethod
    def _scenario_kwargs(p: dict) -> dict:
        """The scenario's constructor arguments; 0 keeps the scenario's default."""
        differential = {name: p[name] for name in DIFFERENTIAL_KWARGS} if p["drive"] == "differential" else {}
        return {**{kwarg: p[name] or None for name, kwarg in SCENARIO_KWARGS.items()}, "num_agents": p["num_agents"],
                **differential}

    def configure(self) -> None:
        """The scenario, every topic and service, and the first episode (nothing steps until activated)."""
        p = self.params
        # 0 keeps the scenario's default; the scenario itself refuses what it does not take.
        self.env = make_env(p["scenario"], **self._scenario_kwargs(p))
        self.seed: int = p["seed"]
        self.seed_each_episode: bool = p["seed_each_episode"]
        self.dynamics = getattr(self.env, "dynamics", None)  # continuous worlds: what cmd_vel is tracked with
        self.differential = p["drive"] == "differential"
        self.robot_ids = tuple(range(1, len(self.env.possible_agents) + 1))
        self.agent_names = [agent_name(rid) for rid in self.robot_ids]
        self.task_names = list(self.env.task_names)
        self.gate = ActionGate(self.robot_ids, self.env.action_space(self.agent_names[0]),
                               latest_wins=self.mode == "realtime", max_age=self._max_action_age())

        self.clock_pub = self.create_publisher(Clock, CLOCK, STATE_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, MARKERS, MARKER_QOS)
        self.stats_pub = self.create_publisher(EpisodeStats, EPISODE_STATS, STATS_QOS)
        self.status_pub = self.create_publisher(WorldStatus, WORLD_STATUS, STATUS_QOS)
        self.deadline = StepDeadline(self._timeout_check_period())
        self.targets_pub = self.create_publisher(PoseArray, TARGETS, TARGETS_QOS)
        self.walls = hasattr(self.env, "laser_scans")  # the walls world: a map and a scan per robot
        self.tf = TfBroadcaster(self, self.robot_ids, laser=self.walls)
        self.map_pub = self.create_publisher(OccupancyGrid, MAP, MAP_QOS) if self.walls else None
        self.scan_pubs = ({rid: self.create_publisher(LaserScan, robot_topic(rid, "scan"), SCAN_QOS)
                           for rid in self.robot_ids} if self.walls else {})
        self.published_map = None  # the OccupancyMap last sent on /map
        self.wall_boxes = 0  # wall markers last sent
        self.velocity_commands: dict[int, np.ndarray] = {}  # realtime: robots driven by cmd_vel
        self.obs_pubs = {}
        self.reward_pubs = {}
        self.odom_pubs = {}
        self.action_subs = {}
        for rid in self.robot_ids:
            self.obs_pubs[rid] = self.create_publisher(Observation, robot_topic(rid, "observation"), TRAINING_QOS)
            self.reward_pubs[rid] = self.create_publisher(RewardVector, robot_topic(rid, "reward"), TRAINING_QOS)
            self.odom_pubs[rid] = self.create_publisher(Odometry, robot_topic(rid, "odom"), STATE_QOS)
            self.action_subs[rid] = self.create_subscription(
                Action, robot_topic(rid, "action"), lambda msg, rid=rid: self._on_action(rid, msg), TRAINING_QOS)
            if self.dynamics is not None:
                self.create_subscription(Twist, robot_topic(rid, "cmd_vel"),
                                         lambda msg, rid=rid: self._on_cmd_vel(rid, msg), INPUT_QOS)
        # Always subscribed, so flow control starts by itself whenever a trainer joins the graph.
        self.progress_sub = self.create_subscription(UInt64, TRAINER_PROGRESS, self._on_trainer_progress,
                                                     PROGRESS_QOS)
        self.grant_sub = self.create_subscription(UInt64, TRAINER_GRANT, self._on_trainer_grant, GRANT_QOS)
        self.create_service(ResetSimulation, RESET_SERVICE, self._on_reset)
        self.create_service(StepSimulation, STEP_SERVICE, self._on_step)

        self.episode = 0
        self.step_index = 0
        self.episodes_done = 0
        self.sim_time = 0.0  # seconds since the world started, across episodes
        self.episode_start_time = 0.0
        self.observations: dict[str, np.ndarray] = {}
        self.tally = EpisodeTally(np.zeros(len(self.task_names)))
        self.last_odom_wall = 0.0
        self.last_marker_wall = 0.0

        self._reset_episode(seed=self.seed)
        self._publish_status()
        wall_timer(self, 2.0, self._check_graph)
        self.get_logger().info(
            f"world: {p['scenario']} with {len(self.robot_ids)} robots, tasks {self.task_names}, mode {self.mode}")

    def activate(self) -> None:
        """Step: lockstep waits for the graph (or resumes the step it paused in), realtime runs at the rate."""
        self.deadline.open(time.monotonic())
        self._publish_status()
        # Timers run on the steady clock: the world is the /clock source, never its follower.
        if self.mode == "lockstep":
            if self.state is WorldState.WAITING:
                self.start_timer = wall_timer(self, 0.05, self._try_start)
                self.running_timers.append(self.start_timer)
            self.timeout_timer = wall_timer(self, self.deadline.period, self._check_timeout)
            self.running_timers.append(self.timeout_timer)
            if self.state is WorldState.STEPPING and self.gate.complete:  # actions that came while inactive
                self._advance()
        else:
            if self.state is WorldState.WAITING:
                self.state = WorldState.STEPPING
            self._publish_observations(done=False)
            self.tick_timer = wall_timer(self, 1.0 / self.rate, self._realtime_tick)
            self.running_timers.append(self.tick_timer)

    def deactivate(self) -> None:
        """Pause: no step until activated again; the episode, its step and the actions held are kept."""
        for timer in self.running_timers:
            self.destroy_timer(timer)
        self.running_timers = []
        self.tick_timer = self.timeout_timer = None
        self._publish_status()

    def cleanup(self) -> None:
        self.env = None
        self.state = WorldState.WAITING

    def finish(self) -> None:
        """A finished world waits until its last messages are acknowledged."""
        if self.state is WorldState.FINISHED:
            self.flush()

    # -- parameters at runtime ----------------------------------------------------------------

    def _on_parameter(self, name: str, value: object) -> None:
        """Apply a runtime parameter change (already validated against PARAMETERS)."""
        if name == "rate":
            self.rate = float(value)
            if self.tick_timer is not None:
                self.tick_timer.timer_period_ns = int(1e9 / self.rate)
        elif name in ("action_timeout", "first_action_timeout"):
            setattr(self, name, float(value))
            self.deadline.period = self._timeout_check_period()
            if self.timeout_timer is not None:
                self.timeout_timer.timer_period_ns = int(1e9 * self.deadline.period)
        elif name == "watchdog_timeout":
            self.watchdog.timeout = float(value)
        elif name in ("odom_period", "marker_period"):
            setattr(self, name, float(value))
        elif name == "max_episodes":
            self.max_episodes = int(value)
        elif name == "max_trainer_lag":
            self.flow.max_lag = int(value)
            if self.state is WorldState.HELD:
                self._offer_next_step()
        if name in ("rate", "watchdog_timeout") and self.gate is not None:
            self.gate.max_age = self._max_action_age()

    def _on_map_change(self, params: list[Parameter]) -> SetParametersResult:
        """``map`` at run time: the scenario checks the new map before taking it (from the next episode); a map it
        cannot use is refused in one logged line, and the world keeps serving the map it has."""
        for param in params:
            if param.name != "map" or self.env is None:
                continue
            if not hasattr(self.env, "change_map"):
                return SetParametersResult(successful=False, reason=f"scenario {self.params['scenario']} has no map")
            try:
                self.env.change_map(param.value or None)
            except MapError as err:
                why = f"map:={param.value!r} refused, the world keeps its map: {' '.join(str(err).split())}"
                self.get_logger().warning(why)
                return SetParametersResult(successful=False, reason=why)
        return SetParametersResult(successful=True)

    def _timeout_check_period(self) -> float:
        return min(0.1, max(min(self.action_timeout, self.first_action_timeout) / 5.0, 0.005))

    def _max_action_age(self) -> int | None:
        """Realtime: steps after which an action is stale (one older than the watchdog timeout)."""
        return max(1, int(np.ceil(self.watchdog.timeout * self.rate))) if self.mode == "realtime" else None

    def _check_graph(self) -> None:
        """Warn about what mixes foreign data into this graph: a wrong agent id, or another world on its topics."""
        self._check_foreign_robots()
        shared = [pub.topic_name for pub in self.obs_pubs.values() if self.count_publishers(pub.topic_name) > 1]
        if shared:
            self.log.warn("another world", f"another node publishes on {', '.join(shared)}: a second world on this "
                                           "graph (same ROS_DOMAIN_ID and namespace)? Its episodes mix with this "
                                           "one's: agents answer both, and the trainer refuses the repeats as "
                                           "misaligned. Give each world its own domain or namespace", period=30.0)

    def _check_foreign_robots(self) -> None:
        """Warn about action publishers for robots this world does not have (an agent with a wrong --id)."""
        prefix = self.get_namespace().rstrip("/")
        served = set(self.robot_ids)
        for name, _ in self.get_topic_names_and_types():
            match = re.fullmatch(rf"{re.escape(prefix)}/robot(\d+)/action", name)
            if match and int(match.group(1)) not in served and self.count_publishers(name) > 0:
                self.log.warn(f"foreign {name}", f"{name} has a publisher, but this world serves robots "
                                                 f"{self.robot_ids[0]}..{self.robot_ids[-1]}: its actions are "
                                                 "ignored (an agent started with a wrong --id?)", period=30.0)

    # -- episode flow -------------------------------------------------------------------------

    def _reset_episode(self, seed: int | None = None) -> None:
        if self.seed_each_episode:
            seed = self.seed + self.episode
        self.observations, _ = self.env.reset(seed=seed)
        if self.walls and self.env.world.occupancy is not self.published_map:
            self.published_map = self.env.world.occupancy
            self.guard.publish(self.map_pub, occupancy_grid(self.published_map, _stamp(self.sim_time)))
        self.velocity_commands.clear()  # like Actions, velocity commands belong to their episode
        self.step_index = 0
        self.episode_start_time = self.sim_time
        self.tally = EpisodeTally(np.zeros(len(self.task_names)))
        self.gate.open(self.episode, 0)
        self.deadline.open(time.monotonic())

    @property
    def running(self) -> bool:
        return self.state in (WorldState.STEPPING, WorldState.HELD)

    def _try_start(self) -> None:
        """Lockstep starts once every robot's agent (and the trainer, if asked) is matched."""
        if self.state is not WorldState.WAITING:  # a /world/step call started it already
            self.start_timer.cancel()
            return
        waiting = [
            rid for rid in self.robot_ids
            if (self.wait_for_agents and self.action_subs[rid].get_publisher_count() < 1)
            or self.obs_pubs[rid].get_subscription_count() < self.min_obs_subscribers
            or self.reward_pubs[rid].get_subscription_count() < self.min_reward_subscribers
        ]
        if waiting:
            self.log.warn("waiting", f"waiting for agents/subscribers of robots {waiting}")
            return
        if self.stats_pub.get_subscription_count() < self.min_stats_subscribers:
            self.log.warn("waiting", "waiting for subscribers of /world/episode_stats")
            return
        self.start_timer.cancel()
        self.state = WorldState.STEPPING
        self.deadline.open(time.monotonic())
        self.get_logger().info("all robots matched: lockstep starts")
        self._publish_observations(done=False)

    def _advance(self, forced: bool = False) -> None:
        """Simulate the current step with the gate's actions (zero for the missing) and publish."""
        if self.velocity_commands:
            velocities = self.env.snapshot().robot_velocities
            for rid, command in self.velocity_commands.items():
                if self.differential:  # (v, omega) drive the unicycle as given; the action is not used
                    self.env.hold_unicycle_command(rid - 1, *command)
                    action = np.zeros(2)
                else:
                    action = self.dynamics.action_for(velocities[rid - 1], command)
                self.gate.offer(rid, self.episode, self.step_index, action)
        actions, missing = self.gate.take()
        if missing:
            self.tally.missing_actions += len(missing)
            why = "forced step" if forced else ("watchdog" if self.mode == "realtime" else "timeout")
            self.log.warn("missing", f"{why}: robots {missing} had no action for episode {self.episode} "
                                  f"step {self.step_index}; they get a zero action")
        env_actions = {agent_name(rid): a for rid, a in actions.items()}
        self.observations, _, terminations, truncations, infos = self.env.step(env_actions)
        self.sim_time = self.episode_start_time + self.env.snapshot().time
        terminated = any(terminations.values())
        done = terminated or any(truncations.values())
        self.steps_done += 1
        for info in infos.values():
            self.tally.task_returns += info[REWARD_VECTOR_KEY]
            self.tally.collisions += int(info[COLLISIONS_KEY])
        step = self.step_index
        self.last_stepped = (self.episode, step)
        self.step_index += 1
        # The next observations go out first: agents compute while the rewards are being published.
        if done:
            self._publish_observations(done=True)
            self._publish_rewards(step, infos, done, terminated, missing)
            self._finish_episode(success=bool(next(iter(infos.values()))[SUCCESS_KEY]))
        else:
            self.gate.open(self.episode, self.step_index)
            self._offer_next_step()
            self._publish_rewards(step, infos, done, terminated, missing)

    def _offer_next_step(self) -> None:
        """Publish the observations that ask for the next actions, unless the flow control holds the world
        (``tdec_sim.core.stepping.FlowControl``: the trainer has fallen behind, or its grant is used up)."""
        if self.mode == "lockstep":
            self.flow.watch(self.progress_sub.get_publisher_count(), self.grant_sub.get_publisher_count(),
                            self.steps_done)
            reason = self.flow.hold_reason(self.steps_done)
            if reason is not None:
                if reason == "trainer_lag":
                    self.log.warn("held", f"holding step {self.step_index}: the trainer is "
                                          f"{self.flow.lag(self.steps_done)} steps behind", period=10.0)
                changed = self.held_by != reason
                self._state, self.held_by = WorldState.HELD, reason
                if changed:
                    self._publish_status()
                return
        self.state = WorldState.STEPPING
        self.deadline.open(time.monotonic())
        self._publish_observations(done=False)

    def _on_trainer_grant(self, msg: UInt64) -> None:
        self.flow.on_grant(msg.data, self.steps_done)
        if self.state is WorldState.HELD and self.is_active:
            self._offer_next_step()

    def _on_trainer_progress(self, msg: UInt64) -> None:
        self.flow.watch(self.progress_sub.get_publisher_count(), self.grant_sub.get_publisher_count(),
                        self.steps_done)
        if self.flow.on_progress(msg.data, self.steps_done):
            self.get_logger().info(f"a trainer joins with {msg.data} transitions learned: the flow control counts "
                                   "from now")
        if self.state is WorldState.HELD and self.is_active:
            self._offer_next_step()

    def _finish_episode(self, success: bool) -> None:
        stats = EpisodeStats()
        stats.header.stamp = _stamp(self.sim_time)
        stats.episode = self.episode
        stats.steps = self.step_index
        stats.task_returns = self.tally.task_returns.tolist()
        stats.task_names = self.task_names
        stats.holistic_return = float(self.tally.task_returns.sum())
        stats.success = success
        stats.collisions = self.tally.collisions
        stats.missing_actions = self.tally.missing_actions
        stats.rejected_actions = self.tally.rejected_actions
        stats.publish_failure_topics, stats.publish_failures = self.guard.fields()
        self.guard.publish(self.stats_pub, stats)
        self.episodes_done += 1
        if self.max_episodes and self.episodes_done >= self.max_episodes:
            self.get_logger().info(f"finished {self.episodes_done} episodes; stopping")
            self.state = WorldState.FINISHED
            return
        self.episode += 1
        self._reset_episode()
        self._offer_next_step()

    # -- inputs -------------------------------------------------------------------------------

    def _on_action(self, topic_robot: int, msg: Action) -> None:
        if msg.robot_id != topic_robot:
            verdict = "unknown_robot"
            self.gate.counts[verdict] += 1
            why = f"robot_id {msg.robot_id} on {robot_topic(topic_robot, 'action')}, which takes robot_id {topic_robot}"
        else:
            verdict = self.gate.offer(topic_robot, msg.episode, msg.step, as_numpy(msg.data))
            why = f"robot {topic_robot}"
        if verdict not in (ACCEPTED, CLIPPED):
            self.tally.rejected_actions += 1
            self.log.warn(f"reject-{verdict}", f"rejected action of {why} (episode {msg.episode} step {msg.step}; "
                          f"collecting episode {self.gate.episode} step {self.gate.step}): {verdict}; "
                          f"total {dict(self.gate.counts)}")
            return
        self.watchdog.heard(topic_robot, time.monotonic())
        self.velocity_commands.pop(topic_robot, None)  # the latest command wins: now an Action
        if self.mode == "lockstep" and self.is_active and self.state is WorldState.STEPPING and self.gate.complete:
            self._advance()

    def _on_cmd_vel(self, robot: int, msg: Twist) -> None:
        """A velocity command for ``robot``: held (latest wins) and tracked at every realtime step."""
        if self.mode != "realtime":
            self.log.warn("cmd_vel-lockstep", f"ignoring robot{robot}/cmd_vel: velocity commands drive a realtime "
                                              "world (mode:=realtime); lockstep steps on per-step Actions")
            return
        command = np.array([msg.linear.x, msg.angular.z if self.differential else msg.linear.y])
        if not np.isfinite(command).all():
            self.tally.rejected_actions += 1
            self.log.warn("cmd_vel-bad", f"rejected robot{robot}/cmd_vel {command.tolist()}: not finite")
            return
        self.velocity_commands[robot] = command
        self.watchdog.heard(robot, time.monotonic())

    def _check_timeout(self) -> None:
        if self.state is WorldState.HELD:  # the trainer may have gone: look again
            self._offer_next_step()
            return
        timeout = self.action_timeout if self.steps_done else self.first_action_timeout
        stalled = self.deadline.stalled
        due = self.deadline.check(time.monotonic(), timeout)
        if self.deadline.stalled > stalled:
            self.log.warn("stalled", f"the world itself did not run for {self.deadline.stalled - stalled:.1f} s "
                                     "(a loaded CPU, a stop): not counted against the agents' action timeout",
                          period=10.0)
        if due and self.state is WorldState.STEPPING:
            self._advance()

    def _realtime_tick(self) -> None:
        if self.state is not WorldState.STEPPING:
            return
        for rid in self.watchdog.silent(self.robot_ids, time.monotonic()):
            self.gate.drop(rid)
            self.velocity_commands.pop(rid, None)
        self._advance()

    def _refused_while_inactive(self, response):
        response.result.result = SimulationResult.RESULT_INCORRECT_STATE
        response.result.error_message = f"the world is {self.lifecycle_state}: activate it first (lifecycle)"
        return response

    def _on_reset(self, request: ResetSimulation.Request, response: ResetSimulation.Response):
        if not self.is_active:
            return self._refused_while_inactive(response)
        scopes = ResetSimulation.Request
        if request.scope not in (scopes.SCOPE_DEFAULT, scopes.SCOPE_STATE, scopes.SCOPE_ALL):
            response.result.result = SimulationResult.RESULT_OPERATION_FAILED
            response.result.error_message = (
                f"scope {request.scope} is not supported: {scopes.SCOPE_DEFAULT} (default) or {scopes.SCOPE_STATE} "
                f"(state) start the next episode, {scopes.SCOPE_ALL} (all) also restarts episodes and sim time")
            return response
        if request.scope == ResetSimulation.Request.SCOPE_ALL:
            self.episode = 0
            self.episodes_done = 0
            self.sim_time = 0.0
            seed = request.seed if request.seed >= 0 else None
            self.seed = self.seed if seed is None else seed
        else:
            self.episode += 1
            seed = None
        self._reset_episode(seed=seed)
        if self.running or self.mode == "realtime":
            self.state = WorldState.STEPPING
            self._publish_observations(done=False)
        elif self.state is WorldState.FINISHED:
            self.state = WorldState.WAITING
        response.result.result = SimulationResult.RESULT_OK
        return response

    def _on_step(self, request: StepSimulation.Request, response: StepSimulation.Response):
        if not self.is_active:
            return self._refused_while_inactive(response)
        if self.state is WorldState.FINISHED:
            response.result.result = SimulationResult.RESULT_INCORRECT_STATE
            response.result.error_message = "the world has finished its max_episodes"
            return response
        if not 1 <= request.steps <= MAX_SERVICE_STEPS:
            response.result.result = SimulationResult.RESULT_OPERATION_FAILED
            response.result.error_message = f"steps must be in 1..{MAX_SERVICE_STEPS}"
            return response
        self.state = WorldState.STEPPING
        for _ in range(request.steps):
            self._advance(forced=True)
            if self.state is WorldState.FINISHED:
                break
        response.result.result = SimulationResult.RESULT_OK
        return response

    # -- outputs ------------------------------------------------------------------------------

    def _publish_status(self) -> None:
        """The world's state on world/status (lifecycle-inactive shows as inactive; the state under it is kept)."""
        if self.status_pub is None:
            return
        state = self._state if self.is_active or self._state is WorldState.FINISHED else WorldState.INACTIVE
        msg = WorldStatus(state=state.value, held_by=self.held_by or "", steps_done=self.steps_done,
                          last_episode=self.last_stepped[0], last_step=self.last_stepped[1],
                          trainer_transitions=self.flow.transitions, trainer_lag=self.flow.lag(self.steps_done),
                          max_trainer_lag=self.flow.max_lag, stalled_seconds=self.deadline.stalled)
        msg.header.stamp = _stamp(self.sim_time)
        self.guard.publish(self.status_pub, msg)

    def _publish_observations(self, done: bool) -> None:
        """Every robot's observation; with them odometry, targets, TF and the clock (the physical state).

        An episode's last observation (``done``) is for learning only: the world resets at once, so
        the physical state published is the next episode's start, at the same simulated time. A node
        acting on each new /clock (the deploy node) thus sees the new episode, never the old one.
        """
        stamp = _stamp(self.sim_time)
        now = time.monotonic()
        publish_odom = not done and now - self.last_odom_wall >= self.odom_period
        if publish_odom:
            self.last_odom_wall = now
        snap = self.env.snapshot()
        for i, rid in enumerate(self.robot_ids):
            obs = Observation()
            obs.header.stamp = stamp
            obs.header.frame_id = WORLD_FRAME  # positions in the observation are world coordinates
            obs.robot_id = rid
            obs.episode = self.episode
            obs.step = self.step_index
            obs.data = to_field(self.observations[agent_name(rid)])
            obs.done = done
            self.guard.publish(self.obs_pubs[rid], obs)
            if not publish_odom:
                continue
            heading, turn_rate = ((0.0, 0.0) if snap.robot_headings is None else
                                  (snap.robot_headings[i], snap.robot_angular_velocities[i]))
            self.guard.publish(self.odom_pubs[rid], odometry(rid, stamp, snap.robot_positions[i],
                                                             snap.robot_velocities[i], heading, turn_rate))
        if publish_odom:
            self.guard.publish(self.targets_pub, target_poses(snap, stamp))
            if self.walls:
                scans, scanner = self.env.laser_scans(), self.env.world.scanner
                for i, rid in enumerate(self.robot_ids):
                    self.guard.publish(self.scan_pubs[rid], laser_scan(rid, stamp, scans.ranges[i], scans.hit[i],
                                                                       scanner, self.env.dt))
            self.tf.publish(stamp, snap.robot_positions, snap.robot_headings, send=self.guard.publish)
        if done:
            return
        self.guard.publish(self.clock_pub, Clock(clock=stamp))
        if self.marker_period > 0 and time.monotonic() - self.last_marker_wall >= self.marker_period:
            self.last_marker_wall = time.monotonic()
            rectangles = self.env.world.rectangles if self.walls else None
            self.guard.publish(self.marker_pub, world_markers(snap, stamp, self.differential, rectangles,
                                                              self.wall_boxes))
            self.wall_boxes = 0 if rectangles is None else len(rectangles)

    def _publish_rewards(self, step: int, infos: dict, done: bool, terminated: bool, missing: list[int]) -> None:
        stamp = _stamp(self.sim_time)
        for rid in self.robot_ids:
            vector = np.asarray(infos[agent_name(rid)][REWARD_VECTOR_KEY], np.float64)
            msg = RewardVector()
            msg.header.stamp = stamp
            msg.header.frame_id = base_link(rid)
            msg.robot_id = rid
            msg.episode = self.episode
            msg.step = step
            msg.rewards = to_field(vector, "d")
            msg.task_names = self.task_names
            msg.total = float(vector.sum())
            msg.action_missing = rid in missing
            msg.done = done
            msg.terminated = terminated
            self.guard.publish(self.reward_pubs[rid], msg)

    def _refuse_sim_time(self) -> None:
        """The world publishes /clock: ignore ``use_sim_time`` at start-up (warn), refuse it at run time."""
        if self.get_parameter("use_sim_time").value:
            self.get_logger().warning(
                "use_sim_time:=true ignored: the world is the /clock source (it publishes its simulated time), "
                "so it cannot also run on it; set use_sim_time on the nodes that follow the world")
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])

        def refuse(params: list[Parameter]) -> SetParametersResult:
            if any(q.name == "use_sim_time" and q.value is True for q in params):
                return SetParametersResult(successful=False, reason=(
                    "the world is the /clock source: it publishes its simulated time and cannot run on it"))
            return SetParametersResult(successful=True)

        self.add_on_set_parameters_callback(refuse)

    def flush(self, timeout: float = 2.0) -> None:
        """Wait until subscribers acknowledged what was published, so nothing is lost at exit."""
        deadline = Duration(seconds=timeout)
        for pub in (*self.obs_pubs.values(), *self.reward_pubs.values(), self.stats_pub):
            pub.wait_for_all_acked(deadline)


def main(args: list[str] | None = None) -> None:
    exit_on_help(args, __doc__, PARAMETERS)
    init(args)
    node = create_node_or_exit(WorldNode)
    node.start()  # autostart: configure and activate, as `ros2 run` always did

    def finished() -> bool:
        return node.state is WorldState.FINISHED or node.finalized

    run_node(node, until=finished, before_exit=node.stop)  # the shutdown transition: flush when finished


if __name__ == "__main__":
    main()
