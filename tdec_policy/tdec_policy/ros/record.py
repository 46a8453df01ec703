"""`ros2 run tdec_policy record`: record topics into a rosbag2 bag (MCAP), as `ros2 bag record` would.

rosbag2 is not installable on this stack, so this node does its job: it subscribes raw (CDR bytes,
never deserialised) to the chosen topics, or to every topic of the graph as topics appear, with a QoS
that every publisher's offer satisfies, and writes a bag directory through ``tdec_policy.ros.bag``.

Parameters:
  topics (string array, default empty): topics to record; empty records every topic except
    /rosout and /parameter_events, including topics that appear later -- in a namespace
    (``-r __ns:=/fleet1``) only the topics under it, so one fleet's recorder skips the others.
  output (string, default bag_<YYYY_MM_DD-HH_MM_SS>): bag directory to create; must not exist.

SIGINT and SIGTERM close the bag (MCAP summary, final metadata.yaml) and exit 0.

It spins rclpy's EventsExecutor: at 12k messages/s (1000 lockstep steps/s of 3 robots) that records
every message on about a fifth of a core, where SingleThreadedExecutor lost ~10% at twice the CPU.
The EventsExecutor cannot pass message info to a callback, so a message's publish time in the bag
is its receive time, like its log time.
"""

from __future__ import annotations

import time
from pathlib import Path

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.topic_endpoint_info import TopicEndpointInfo

from tdec_policy.ros.bag import BagWriter, message_class, message_definition
from tdec_sim.ros.plumbing import (
    Param,
    ParameterError,
    StartupError,
    create_node_or_exit,
    declare_parameters,
    exit_on_help,
    init,
    run_node,
    wall_timer,
)

# Topics every node offers: recording them by default would only add noise.
_DEFAULT_EXCLUDED = frozenset({"/rosout", "/parameter_events"})
_DISCOVERY_PERIOD_S = 0.25
_REFRESH_PERIOD_S = 2.0
# Reader queue per topic: absorbs bursts and the pauses of chunk writes and metadata refreshes.
_DEPTH = 1000
PARAMETERS = {
    "topics": Param(Parameter.Type.STRING_ARRAY, "topics to record; empty records every topic but /rosout and "
                                                 "/parameter_events, including topics that appear later",
                    fixed="the bag's topics are chosen at start"),
    "output": Param("", "bag directory to create (must not exist); empty: bag_<YYYY_MM_DD-HH_MM_SS>",
                    fixed="the bag is opened at start"),
}


def request_qos(offers: list[TopicEndpointInfo]) -> QoSProfile:
    """The most demanding QoS every offer satisfies (rosbag2's Rosbag2QoS::adapt_request_to_offers)."""
    reliable = all(o.qos_profile.reliability == QoSReliabilityPolicy.RELIABLE for o in offers)
    latched = all(o.qos_profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=QoSHistoryPolicy.KEEP_LAST, depth=_DEPTH,
        reliability=QoSReliabilityPolicy.RELIABLE if reliable else QoSReliabilityPolicy.BEST_EFFORT,
        durability=QoSDurabilityPolicy.TRANSIENT_LOCAL if latched else QoSDurabilityPolicy.VOLATILE)


class Recorder(Node):
    """Subscribes raw to the recorded topics and appends every message to a ``BagWriter``."""

    def __init__(self) -> None:
        super().__init__("recorder")
        p = declare_parameters(self, PARAMETERS)
        topics = p["topics"] or []
        output = p["output"] or time.strftime("bag_%Y_%m_%d-%H_%M_%S")
        try:
            self._wanted = {self.resolve_topic_name(topic) for topic in topics}
        except (ValueError, RuntimeError) as err:
            raise StartupError(f"recorder: parameter topics:={list(topics)} holds an invalid topic name: {err}"
                               ) from None
        if Path(output).exists():
            raise ParameterError("recorder", "output", output, "a bag directory that does not exist yet: "
                                 "a bag is never appended to or overwritten")
        self._bag = BagWriter(Path(output))
        self._recorded: dict[str, Subscription] = {}
        self._ignored: set[str] = set()  # topics that cannot be recorded, warned about once
        # Wall-time timers: under use_sim_time, ROS-time timers would stop while no /clock is published.
        wall_timer(self, _DISCOVERY_PERIOD_S, self._discover)
        wall_timer(self, _REFRESH_PERIOD_S, self._bag.refresh)
        self._discover()
        what = ", ".join(sorted(self._wanted)) if self._wanted else "all topics"
        self.get_logger().info(f"recording {what} into {self._bag.path}")

    def _discover(self) -> None:
        """Subscribe to recorded topics that have appeared since the last call."""
        for name, types in self.get_topic_names_and_types():
            if name in self._recorded or name in self._ignored:
                continue
            if not (name in self._wanted if self._wanted else self._by_default(name)):
                continue
            if len(types) != 1:
                self._ignore(name, f"it has several types {types}")
                continue
            offers = self.get_publishers_info_by_topic(name)
            if offers:  # the QoS to request depends on the offers, so wait for a publisher
                self._subscribe(name, types[0], offers)

    def _by_default(self, name: str) -> bool:
        """Recorded without a ``topics`` list: every topic, or in a namespace only that namespace's."""
        ns = self.get_namespace().rstrip("/")
        return name not in _DEFAULT_EXCLUDED and (not ns or name.startswith(ns + "/"))

    def _subscribe(self, name: str, type_name: str, offers: list[TopicEndpointInfo]) -> None:
        try:
            msg_class = message_class(type_name)
        except (ImportError, AttributeError, ValueError) as err:
            self._ignore(name, f"its type {type_name} is not importable ({err})")
            return
        try:
            definition = message_definition(type_name)
        except (LookupError, ValueError) as err:
            self.get_logger().warning(f"{name}: recording without a schema: {err}")
            definition = ""
        qos = request_qos(offers)
        if len({o.qos_profile.reliability for o in offers}) > 1:
            self.get_logger().warning(f"{name}: mixed reliability offered; subscribing best effort")
        channel = self._bag.add_topic(name, type_name, [o.qos_profile for o in offers],
                                      str(offers[0].topic_type_hash), definition)
        write = self._bag.write
        now = time.time_ns

        def on_message(data: bytes) -> None:
            stamp = now()
            write(channel, data, stamp, stamp)

        self._recorded[name] = self.create_subscription(msg_class, name, on_message, qos, raw=True)
        self.get_logger().info(f"subscribed to {name} [{type_name}]")

    def _ignore(self, name: str, reason: str) -> None:
        self._ignored.add(name)
        self.get_logger().warning(f"not recording {name}: {reason}")

    def close(self) -> None:
        """Finish the bag and log what was recorded."""
        self._bag.close()
        counts = self._bag.counts()
        for name, count in counts.items():
            self.get_logger().info(f"{name}: {count} messages")
        self.get_logger().info(f"closed {self._bag.path}: {sum(counts.values())} messages")


def main(args: list[str] | None = None) -> None:
    exit_on_help(args, __doc__, PARAMETERS)
    init(args)  # a signal only asks the spin loop to stop: the bag is closed after the last callback returned
    recorder = create_node_or_exit(Recorder)
    run_node(recorder, before_exit=recorder.close)


if __name__ == "__main__":
    main()
