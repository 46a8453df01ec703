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
import contextlib
import dataclasses
import difflib
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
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
WORLD_STATUS = "world/status"  # tdec_msgs/WorldStatus, on every change of the world's state
RESET_SERVICE = "world/reset"
STEP_SERVICE = "world/step"
TRAINER_STATS = "trainer/stats"
TRAINER_PROGRESS = "trainer/progress"
# std_msgs/UInt64 from an on-policy trainer: the world may take this many more steps, then holds for the next grant
TRAINER_GRANT = "trainer/steps_granted"
TARGETS = "targets"  # geometry_msgs/PoseArray, fleet level like robot<i>/...
MAP = "map"  # nav_msgs/OccupancyGrid of the walls world, as map_server names it (fleet level)
WORLD_FRAME = "world"
ROBOT_TOPICS = ("observation", "action", "reward", "odom", "scan", "actor_weights", "cmd_vel")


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

# Observations, actions and rewards. Both guarantees at once (measurements in the README's QoS section):
# - Writers keep the last TRAINING_DEPTH samples (reliable KEEP_LAST), so a reader that stops reading
#   (a suspended `ros2 topic echo`, a SIGSTOPped recorder) can only lose its own samples: the writer
#   overwrites what that reader never acknowledged instead of blocking. A KEEP_ALL writer here blocks
#   each publish for Fast DDS's max_blocking_time (100 ms) once 5000 samples wait for a stopped reader,
#   then fails ("RCLError: Failed to publish"), which stopped the world.
# - The trainer loses nothing: the world's flow control (max_trainer_lag) never lets it fall more than
#   MAX_TRAINER_LAG steps behind, far fewer samples per topic than TRAINING_DEPTH, and it reads with
#   TRAINER_QOS (KEEP_ALL on the reader side: its queue never overwrites what it has not taken yet).
TRAINING_DEPTH = 1000
MAX_TRAINER_LAG = 400  # per topic at most 2 x (lag + one progress report) samples wait: under TRAINING_DEPTH
TRAINING_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=TRAINING_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
TRAINER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# The trainer's progress (transitions learned) is state: the newest count is all the world's flow control needs.
PROGRESS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
# The latest grant is state too, latched: a world that (re)starts gets it at once.
GRANT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Odometry and clock are state: a viewer wants the newest; reliable so RViz's defaults match.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Markers are latched so a viewer that connects late still draws the world.
MARKER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
STATS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
# The world's status changes: latched, so a late subscriber learns the current state at once, and deep enough that
# one that keeps up sees every change (a hold, a release, the next hold) in order.
STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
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
# The map as nav2's map_server offers it: reliable, transient local, the newest only, so a late joiner
# (a planner, a viewer, the recorder) gets it at once.
MAP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Scans, like odometry, are state: reliable keep-last (a SensorDataQoS subscriber, best effort, matches it).
SCAN_QOS = STATE_QOS
# REP 105 / tf2: /tf like tf2_ros's TransformBroadcaster (reliable, keep last 100), /tf_static latched.
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)

# -- parameters -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Range:
    """Numbers from ``low`` to ``high`` (either may be open); ``above``: strictly greater than ``low``."""

    low: float | None = None
    high: float | None = None
    above: bool = False

    def allows(self, value: object) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float) or value != value:  # NaN
            return False
        if self.low is not None and (value <= self.low if self.above else value < self.low):
            return False
        return self.high is None or value <= self.high

    def __str__(self) -> str:
        if self.low is not None and self.high is not None and not self.above:
            return f"{self.low}..{self.high}"
        parts = [] if self.low is None else [f"{'>' if self.above else '>='} {self.low}"]
        return " and ".join(parts + ([] if self.high is None else [f"<= {self.high}"]))


@dataclass(frozen=True)
class OneOf:
    """One of a few values."""

    values: tuple

    def allows(self, value: object) -> bool:
        return value in self.values

    def __str__(self) -> str:
        return "one of " + ", ".join(map(str, self.values))


@dataclass(frozen=True)
class Param:
    """One row of a node's parameter table.

    ``runtime``: ``ros2 param set`` may change it while the node runs (validated, then applied by
    the node's ``on_change``); otherwise it is read-only and ``fixed`` says why.
    """

    default: object
    description: str
    allowed: Range | OneOf | None = None
    runtime: bool = False
    fixed: str = "read at start"


ParameterTable = dict[str, "Param | tuple[object, str]"]
_TYPE_NAMES = {bool: "a boolean (true/false)", int: "an integer", float: "a number", str: "a string"}


class StartupError(ValueError):
    """A node cannot start with what it was given; :func:`create_node_or_exit` prints this one line, exits 2."""


class ParameterError(StartupError):
    """A parameter value of the wrong type or outside what its table row allows."""

    def __init__(self, node: str, name: str, value: object, allowed: str) -> None:
        super().__init__(f"{node}: parameter {name}:={_shown(value)} is not allowed ({allowed})")


def _shown(value: object) -> str:
    return str(value).lower() if isinstance(value, bool) else (repr(value) if isinstance(value, str) else str(value))


def _row(entry: Param | tuple[object, str]) -> Param:
    return entry if isinstance(entry, Param) else Param(*entry)


def _expected(default: object) -> str:
    if isinstance(default, Parameter.Type):
        return {Parameter.Type.STRING_ARRAY: "a list of strings"}.get(default, default.name.lower())
    if isinstance(default, list | tuple):
        inner = _TYPE_NAMES.get(type(default[0]), "values") if default else "values"
        return f"a list of {inner.removeprefix('an ').removeprefix('a ')}s"
    return _TYPE_NAMES.get(type(default), type(default).__name__)


def check_value(name: str, row: Param, value: object) -> str | None:
    """Why ``value`` is not allowed for parameter ``name`` (None when it is)."""
    if row.allowed is not None and not row.allowed.allows(value):
        return f"allowed: {row.allowed}"
    if isinstance(row.default, list | tuple) and isinstance(value, list | tuple) and row.default and not value:
        return "expects a non-empty list"
    return None


def _descriptor(row: Param) -> ParameterDescriptor:
    status = "settable at runtime" if row.runtime else f"read-only: {row.fixed}"
    allowed = f"; allowed: {row.allowed}" if row.allowed is not None else ""
    return ParameterDescriptor(description=f"{row.description} ({status}{allowed})",
                               additional_constraints=str(row.allowed or ""), read_only=not row.runtime)


def declare_parameters(node: Node, table: ParameterTable, on_change: Callable[[str, object], None] | None = None,
                       defaults: dict[str, object] | None = None) -> dict[str, object]:
    """Declare a node's parameters from its table, check every value, and return them by name.

    A row is a :class:`Param` (or a plain ``(default, description)``: read-only, anything of the
    default's type). A value of the wrong type (``num_agents:=abc``) or outside what the row allows
    raises :class:`ParameterError`; an integer given for a float parameter is taken as that float.
    Runtime rows accept ``ros2 param set``: the same check runs in a parameter callback, which
    refuses a bad value with the reason, and ``on_change(name, value)`` applies a good one.
    ``defaults`` replaces rows' defaults that depend on parameters declared before (the scenario's robots).
    """
    rows = {name: _row(entry) for name, entry in table.items()}
    for name, value in (defaults or {}).items():
        rows[name] = dataclasses.replace(rows[name], default=value)
    values: dict[str, object] = {}
    for name, row in rows.items():
        default = list(row.default) if isinstance(row.default, tuple) else row.default
        override = node._parameter_overrides.get(name)
        given = override.value if override is not None else default
        ignore_override = False
        if isinstance(default, float) and isinstance(given, int) and not isinstance(given, bool):
            default, ignore_override = float(given), True  # `rate:=20` means 20.0
        try:
            node.declare_parameter(name, default, _descriptor(row), ignore_override=ignore_override)
        except InvalidParameterTypeException:
            raise ParameterError(node.get_name(), name, given, f"expects {_expected(default)}") from None
        values[name] = node.get_parameter_or(name).value  # a typed row without a default: None unless given
        reason = check_value(name, row, values[name])
        if reason is not None:
            raise ParameterError(node.get_name(), name, values[name], reason)
    runtime = {name: row for name, row in rows.items() if row.runtime}
    if runtime:
        _accept_runtime_changes(node, runtime, on_change)
    return values


def _accept_runtime_changes(node: Node, rows: dict[str, Param], on_change: Callable[[str, object], None] | None
                            ) -> None:
    def coerce(parameters: list[Parameter]) -> list[Parameter]:  # `ros2 param set /world rate 20` means 20.0
        return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                if p.name in rows and isinstance(rows[p.name].default, float) and p.type_ == Parameter.Type.INTEGER
                else p for p in parameters]

    def validate(parameters: list[Parameter]) -> SetParametersResult:
        for p in parameters:
            if p.name in rows:
                reason = check_value(p.name, rows[p.name], p.value)
                if reason is not None:
                    why = f"{p.name}:={_shown(p.value)} refused: {reason}"
                    return SetParametersResult(successful=False, reason=why)
        return SetParametersResult(successful=True)

    def apply(parameters: list[Parameter]) -> None:
        for p in parameters:
            if p.name in rows:
                if on_change is not None:
                    on_change(p.name, p.value)
                node.get_logger().info(f"parameter {p.name} set to {_shown(p.value)}")

    node.add_pre_set_parameters_callback(coerce)
    node.add_on_set_parameters_callback(validate)
    node.add_post_set_parameters_callback(apply)


def warn_undeclared_parameters(node: Node) -> list[str]:
    """Warn, with the closest declared name, about every parameter given to ``node`` that it does not declare.

    ROS keeps such a value without a word (``-p rat:=20`` for ``rate``, ``-p drive:=differential`` on a
    world without that parameter); called once the node has declared all of its own. Returns the warnings.
    """
    declared = set(node._parameters)
    warnings = []
    for name in sorted(set(node._parameter_overrides) - declared):
        if name.startswith("qos_overrides."):  # rclpy declares these when a publisher allows them
            continue
        close = difflib.get_close_matches(name, declared, n=1)
        hint = f"did you mean {close[0]}?" if close else f"it declares {', '.join(sorted(declared))}"
        warnings.append(f"parameter {name} is not a parameter of {node.get_fully_qualified_name()} and is "
                        f"ignored; {hint}")
        node.get_logger().warning(warnings[-1])
    return warnings


def create_node_or_exit(factory: Callable[[], Node]) -> Node:
    """Construct a node; a :class:`StartupError` ends the process with its one line and exit code 2, and a
    parameter the node does not declare is warned about (:func:`warn_undeclared_parameters`)."""
    try:
        node = factory()
    except StartupError as err:
        sys.stderr.write(f"{err}\n")
        sys.stderr.flush()
        rclpy.try_shutdown()
        sys.exit(2)
    warn_undeclared_parameters(node)
    return node


# -- logs and publishing ------------------------------------------------------------------------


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


class PublishGuard:
    """Publishes without ever raising: a failed publish is counted per topic, logged at a limited rate, and skipped.

    With the bounded writers above a publish does not block or fail because of a reader; what
    remains (a full transport, a context shutting down) must not stop a node either.
    """

    def __init__(self, log: RateLimitedLog) -> None:
        self.log = log
        self.failures: dict[str, int] = {}

    def publish(self, publisher: Publisher, msg: object) -> bool:
        try:
            publisher.publish(msg)
            return True
        except Exception as err:
            topic = publisher.topic_name
            self.failures[topic] = self.failures.get(topic, 0) + 1
            self.log.warn(f"publish {topic}", f"publish on {topic} failed ({err}); {self.failures[topic]} "
                                              f"failed on this topic so far; going on")
            return False

    def fields(self) -> tuple[list[str], list[int]]:
        """The failures as the ``publish_failure_topics`` / ``publish_failures`` fields of the stats messages."""
        topics = sorted(self.failures)
        return topics, [self.failures[t] for t in topics]


# -- life of a node ---------------------------------------------------------------------------

_stop_requested = threading.Event()


DDS_PROFILES_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"


def use_dds_profile() -> str | None:
    """Make this process's Fast DDS participants use tdec's profile (``config/fastdds_profiles.xml``), unless the
    user names a profile file of their own or another RMW; returns the file in use. Call before the first node.

    Fast DDS repairs a lost reliable sample only when its writer's next heartbeat comes, 3 s by default: a
    lockstep world zero-fills after 1 s, so one action lost to a stalled process (shared memory whose reader
    was not running) cost a whole step. tdec's profile sends those heartbeats every 0.1 s.
    """
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return None
    if DDS_PROFILES_VARIABLE not in os.environ:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            profile = Path(get_package_share_directory("tdec_sim")) / "config" / "fastdds_profiles.xml"
        except PackageNotFoundError:
            return None
        if profile.is_file():
            os.environ[DDS_PROFILES_VARIABLE] = str(profile)
    return os.environ.get(DDS_PROFILES_VARIABLE)


def exit_on_help(args: list[str] | None, summary: str, table: ParameterTable) -> None:
    """``<node> --help`` prints what the node is and its parameters, then exits 0.

    rclpy ignores ``--help``, so without this a user asking a node for its help starts the node (a trainer
    that trains, a recorder that writes a bag). Only the arguments before ``--ros-args`` are read.
    """
    argv = list(sys.argv[1:] if args is None else args[1:])
    own = argv[: argv.index("--ros-args")] if "--ros-args" in argv else argv
    if not {"-h", "--help"} & set(own):
        return
    lines = [summary.strip().splitlines()[0], "", "parameters (--ros-args -p NAME:=VALUE, or --params-file FILE):"]
    for name, entry in table.items():
        row = _row(entry)
        lines.append(f"  {name} (default {row.default!r}{', settable at run time' if row.runtime else ''}): "
                     f"{row.description}")
    with contextlib.suppress(BrokenPipeError):  # `world --help | head`
        print("\n".join(lines), flush=True)
    sys.exit(0)


def init(args: list[str] | None = None) -> None:
    """``rclpy.init`` for a node process whose SIGINT/SIGTERM only ask :func:`run_node` to stop."""
    use_dds_profile()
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


EXIT_LINGER_SECONDS = 1.0  # how long a finalized node still spins, so its last answer reaches the caller


def run_node(node: Node, until: Callable[[], bool] = lambda: False,
             before_exit: Callable[[], None] | None = None) -> None:
    """A node's whole life after construction: spin, then ``before_exit`` (flush, checkpoint), then clean up.

    ``before_exit`` also runs when spinning fails, so a bag is closed and a checkpoint written either way.
    """
    try:
        spin(node, until)
        if getattr(node, "finalized", False):
            # The shutdown transition ends a managed node from inside its own change_state call: keep
            # the node alive a moment so that DDS can deliver, or resend, that answer. Destroyed at
            # once, the caller sometimes waited in vain (seen once under load, in tests/test_lifecycle.py).
            linger_until = time.monotonic() + EXIT_LINGER_SECONDS
            spin(node, lambda: time.monotonic() > linger_until)
    finally:
        try:
            if before_exit is not None:
                before_exit()
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=node.context)
