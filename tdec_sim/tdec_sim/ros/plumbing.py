"""What every tdec node shares: topic names, QoS, parameter declaration, rate-limited logs, spinning.

Both ROS packages use this one module, so a publisher and its subscribers can never disagree on
a name or a QoS, and every node starts, logs and stops the same way.

Names are relative: the node's namespace prefixes them, so one ``-r __ns:=/fleet1`` moves a world
with all its topics and services. ``/clock``, ``/tf`` and ``/tf_static`` stay absolute, as every ROS
tool expects; a fleet that shares its domain with another remaps them into its namespace
(``fleet_remaps``). A robot's own nodes (agent, deploy) live in ``<fleet>/robot<id>``
(``robot_node_args``) and reach fleet-level names through ``fleet_topic``.

Spinning, two choices measured in this rclpy (7.1.x):

- The EventsExecutor processes messages several times faster than the single-threaded executor,
  but its ``spin()`` without a timeout busy-loops at 100% CPU and never fires timers; spinning it
  in 0.1 s slices avoids both, and checks for a stop request every slice.
- rclpy's own signal handlers end in a KeyboardInterrupt raised wherever the interpreter happens to
  be: inside a torch update, a bag write or the shutdown checkpoint itself, which would then be
  lost. :func:`init` installs handlers that only *request* a stop;
  the node then leaves its spin loop between callbacks and runs its ``before_exit`` work in full.
"""

from __future__ import annotations

import array
import re
import signal
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.timer import Timer

# -- names ------------------------------------------------------------------------------------

CLOCK = "/clock"
# TF is absolute by convention too (what RViz and tf2 listeners read); with several fleets on one
# domain each fleet remaps all three into its namespace (``fleet_remaps``).
TF = "/tf"
TF_STATIC = "/tf_static"
MARKERS = "world/markers"
EPISODE_STATS = "world/episode_stats"
RESET_SERVICE = "world/reset"
STEP_SERVICE = "world/step"
TRAINER_STATS = "trainer/stats"
TRAINER_PROGRESS = "trainer/progress"
TARGETS = "targets"  # geometry_msgs/PoseArray, fleet level like robot<i>/...
WORLD_FRAME = "world"
ROBOT_TOPICS = ("observation", "action", "reward", "odom", "actor_weights", "cmd_vel")


def robot_topic(robot_id: int, leaf: str) -> str:
    """``robot<id>/<leaf>``, relative to the namespace of the node that uses it."""
    return f"robot{robot_id}/{leaf}"


def base_link(robot_id: int) -> str:
    """Robot ``robot_id``'s body frame (REP 105's base_link, prefixed like its topics)."""
    return f"robot{robot_id}/base_link"


def fleet_namespace(node_namespace: str, robot_id: int) -> str:
    """The fleet namespace above a node living in ``<fleet>/robot<id>`` ("" for the root)."""
    return node_namespace.rstrip("/").removesuffix(f"/robot{robot_id}")


def fleet_topic(node_namespace: str, robot_id: int, name: str) -> str:
    """A fleet-level name (``targets``, ``robot<j>/...``) for a node living in ``<fleet>/robot<id>``.

    ROS names have no "..": the absolute name is built from the node's own namespace, so a fleet
    namespace above it moves these names too.
    """
    return f"{fleet_namespace(node_namespace, robot_id)}/{name}"


def peer_topic(node_namespace: str, robot_id: int, peer: int, leaf: str) -> str:
    """Peer ``peer``'s topic for a node living in robot ``robot_id``'s namespace (``<fleet>/robot<id>``)."""
    return fleet_topic(node_namespace, robot_id, robot_topic(peer, leaf))


def fleet_remaps(namespace: str) -> list[str]:
    """ROS arguments that put a node in fleet ``namespace``, with the conventionally absolute names.

    ``-r __ns:=<namespace>`` moves every relative name; ``/clock``, ``/tf`` and ``/tf_static`` are
    remapped to ``<namespace>/clock`` etc., so two fleets on one domain keep their sim time and
    transforms apart (a sim-time node follows the clock of its own fleet). Empty for the root.
    """
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    if not ns:
        return []
    args = ["-r", f"__ns:={ns}"]
    for name in (CLOCK, TF, TF_STATIC):
        args += ["-r", f"{name}:={ns}{name}"]
    return args


_NS_REMAP = re.compile(r"^(?P<node>[^:=]+:)?__ns:=(?P<ns>.*)$")


def robot_node_args(argv: Sequence[str], robot_id: int) -> list[str]:
    """``argv`` with any ``__ns`` remap extended to ``<ns>/robot<id>``: a robot's node lives there.

    So ``agent --id 2 --ros-args -r __ns:=/fleet1`` runs as ``/fleet1/robot2/agent`` and finds its
    peers under ``/fleet1``, just as ``agent --id 2`` runs as ``/robot2/agent``. A namespace that
    already ends in ``robot<id>`` (what launch_ros passes for ``namespace="robot2"``) is kept.
    """
    out = list(argv)
    in_ros_args = False
    for k, token in enumerate(out):
        if token == "--ros-args":
            in_ros_args = True
        elif token == "--":
            in_ros_args = False
        elif in_ros_args and token in ("-r", "--remap") and k + 1 < len(out):
            match = _NS_REMAP.match(out[k + 1])
            if match is not None:
                ns = match["ns"].rstrip("/")
                if ns.rsplit("/", 1)[-1] != f"robot{robot_id}":
                    out[k + 1] = f"{match['node'] or ''}__ns:={ns}/robot{robot_id}"
    return out


# -- message fields -------------------------------------------------------------------------


def as_numpy(data: array.array | Sequence[float], dtype: type = np.float32) -> np.ndarray:
    """A numeric message field as numpy: zero-copy for rclpy's ``array.array``, converted otherwise."""
    return np.frombuffer(data, dtype) if isinstance(data, array.array) else np.asarray(data, dtype)


def to_field(values: np.ndarray, typecode: str = "f") -> array.array:
    """Numpy values as the ``array.array`` rclpy stores in a float32[] ("f") or float64[] ("d") field."""
    return array.array(typecode, np.ascontiguousarray(values, "f4" if typecode == "f" else "f8").tobytes())


# -- QoS --------------------------------------------------------------------------------------

# Training depends on observations, actions and rewards: reliable KEEP_ALL, so a sample stays in the
# writer until every reader acknowledged it. Measured here with a reader slowed to 2 ms/message:
# KEEP_LAST depth 1000 lost 1980 of 3000 messages, KEEP_ALL lost none.
TRAINING_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# Odometry and clock are state: a viewer wants the newest; reliable so RViz's defaults match.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Markers are latched so a viewer that connects late still draws the world.
MARKER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
STATS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
# Actor weights: the newest version is all that matters, and a late or restarted agent must get it at once.
WEIGHTS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# Inputs from other stacks (cmd_vel into the world; odometry and targets into the deploy node): best
# effort keep-last subscriptions match reliable and best-effort publishers alike, and only the
# newest message matters.
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
# Targets are state that a late subscriber needs at once (static within an episode): latched.
TARGETS_QOS = MARKER_QOS
# REP 105 / tf2: /tf like tf2_ros's TransformBroadcaster (reliable, keep last 100), /tf_static latched.
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)

# -- parameters and logs ----------------------------------------------------------------------


def declare_parameters(node: Node, table: dict[str, tuple[object, str]]) -> dict[str, object]:
    """Declare each ``name: (default, description)`` read-only with its description; return the values."""
    for name, (default, description) in table.items():
        node.declare_parameter(name, default, ParameterDescriptor(description=description, read_only=True))
    return {name: node.get_parameter(name).value for name in table}


def wall_timer(node: Node, period: float, callback: Callable[[], None]) -> Timer:
    """A timer on the steady clock, for status lines and housekeeping.

    A node's default timers run on ROS time: under ``use_sim_time`` they follow ``/clock`` and stop
    while no clock is published. Only work that belongs to simulated time (a controller's rate)
    should do that.
    """
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


class RateLimitedLog:
    """Warnings at most once per ``period`` seconds per kind, so a flood of bad input cannot flood the log."""

    def __init__(self, node: Node, period: float = 2.0) -> None:
        self._logger = node.get_logger()
        self.period = period
        self._last: dict[str, float] = {}

    def warn(self, key: str, text: str, period: float | None = None) -> None:
        now = time.monotonic()
        if now - self._last.get(key, float("-inf")) >= (self.period if period is None else period):
            self._last[key] = now
            self._logger.warning(text)


# -- life of a node ---------------------------------------------------------------------------

_stop_requested = threading.Event()


def init(args: list[str] | None = None) -> None:
    """``rclpy.init`` for a node process whose SIGINT/SIGTERM only ask :func:`run_node` to stop."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    _stop_requested.clear()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: _stop_requested.set())


def spin(node: Node, until: Callable[[], bool] = lambda: False, slice_seconds: float = 0.1) -> None:
    """Process ``node``'s callbacks until ``until()`` is true, a stop is requested, or rclpy shuts down."""
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while rclpy.ok(context=node.context) and not _stop_requested.is_set() and not until():
            executor.spin_once(timeout_sec=slice_seconds)
    finally:
        executor.shutdown()


def run_node(node: Node, until: Callable[[], bool] = lambda: False,
             before_exit: Callable[[], None] | None = None) -> None:
    """A node's whole life after construction: spin, then ``before_exit`` (flush, checkpoint), then clean up.

    ``before_exit`` also runs when spinning fails, so a bag is closed and a checkpoint written either way.
    """
    try:
        spin(node, until)
    finally:
        try:
            if before_exit is not None:
                before_exit()
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=node.context)
