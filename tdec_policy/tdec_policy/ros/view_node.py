"""`ros2 run tdec_policy view`: the graph served live to Foxglove over its WebSocket protocol, with no ROS desktop.

RViz and foxglove_bridge are not installable from PyPI; foxglove-sdk's WebSocket server is. This node
advertises every topic of the graph (in its namespace) as a Foxglove channel in ROS 2's own encoding
(``cdr`` bytes with the type's ``ros2msg`` definition, as rosbag2 stores them), so Foxglove decodes
each message by its type: ``/world/markers`` (robots and targets) in the 3D panel, a ``/map``
``nav_msgs/OccupancyGrid`` and ``robot<i>/scan`` ``sensor_msgs/LaserScan`` as soon as a world publishes
them, ``robot<i>/reward`` (``tdec_msgs/RewardVector``) in the Plot panel. Two channels are derived by
type, so that they plot and place by name:

* ``<topic>/tasks`` for every RewardVector topic: JSON with one field per sub-task (``target1``, ...),
  ``total``, ``episode``, ``step``;
* ``/view/transforms``: each Odometry's pose as a Foxglove ``FrameTransforms`` (``world`` ->
  ``robot<i>/base_link``), which places base_link data such as scans where no ``/tf`` is published
  (tf2_msgs is not installable here either).

Like foxglove_bridge it subscribes to a topic only while a Foxglove client subscribes to one of its
channels, so an unwatched view costs the graph nothing; the subscription asks for what every publisher
offers (the recorder's rule), so latched topics (``/map``, the markers) arrive at once, and their last
message is replayed to each client that subscribes later.

Parameters: ``port`` (8765, Foxglove's default; 0: any free port, logged), ``host`` (127.0.0.1: this
machine only; 0.0.0.0 to serve the LAN), ``topics`` (empty: every topic but /rosout and /parameter_events).
"""

from __future__ import annotations

import queue
import time
from collections import defaultdict

import foxglove
from foxglove import Channel, Schema
from foxglove.channels import FrameTransformsChannel
from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription

from tdec_msgs.msg import RewardVector
from tdec_policy.ros.bag import message_class, message_definition
from tdec_policy.ros.record import request_qos
from tdec_sim.ros.plumbing import (
    Param,
    Range,
    StartupError,
    create_node_or_exit,
    declare_parameters,
    exit_on_help,
    init,
    run_node,
    wall_timer,
)

FOXGLOVE_PORT = 8765
TRANSFORMS = "/view/transforms"
TASKS = "tasks"  # <reward topic>/tasks
_EXCLUDED = frozenset({"/rosout", "/parameter_events"})
_DISCOVERY_PERIOD_S = 0.5
_PENDING_PERIOD_S = 0.05
ODOMETRY = "nav_msgs/msg/Odometry"
REWARD_VECTOR = "tdec_msgs/msg/RewardVector"
# Named fields of a RewardVector (reward_fields): the sub-tasks' names are the world's, so they are not listed.
TASKS_SCHEMA = {"type": "object", "additionalProperties": {"type": "number"}, "properties": {
    "robot_id": {"type": "integer"}, "episode": {"type": "integer"}, "step": {"type": "integer"},
    "total": {"type": "number"}}}
PARAMETERS = {
    "port": Param(FOXGLOVE_PORT, "TCP port of the Foxglove WebSocket server (0: any free port, logged)",
                  Range(0, 65535), fixed="the server listens from start"),
    "host": Param("127.0.0.1", "address the server listens on: 127.0.0.1 this machine only, 0.0.0.0 every "
                               "interface", fixed="the server listens from start"),
    "topics": Param(Parameter.Type.STRING_ARRAY, "topics to serve; empty: every topic but /rosout and "
                                                 "/parameter_events, including topics that appear later",
                    fixed="the served topics are chosen at start"),
}


def reward_fields(msg: RewardVector) -> dict[str, float | int]:
    """A RewardVector as named, plottable fields: one per sub-task, the total, and where it belongs."""
    return {"robot_id": msg.robot_id, "episode": msg.episode, "step": msg.step,
            **dict(zip(msg.task_names, msg.rewards, strict=True)), "total": msg.total}


def odometry_transform(msg: Odometry) -> FrameTransform:
    """An Odometry's pose as the transform from its frame to its child frame (REP 105's odom -> base_link)."""
    p, q, stamp = msg.pose.pose.position, msg.pose.pose.orientation, msg.header.stamp
    return FrameTransform(timestamp=Timestamp(sec=stamp.sec, nsec=stamp.nanosec),
                          parent_frame_id=msg.header.frame_id, child_frame_id=msg.child_frame_id,
                          translation=Vector3(x=p.x, y=p.y, z=p.z), rotation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w))


class View(Node):
    """Advertises the graph's topics to Foxglove clients and forwards each while a client subscribes to it."""

    def __init__(self) -> None:
        super().__init__("view")
        p = declare_parameters(self, PARAMETERS)
        try:
            self._wanted = {self.resolve_topic_name(topic) for topic in p["topics"] or []}
        except (ValueError, RuntimeError) as err:
            raise StartupError(f"view: parameter topics:={list(p['topics'])} holds an invalid topic name: {err}"
                               ) from None
        self._channels: dict[str, Channel] = {}  # ROS topic -> its cdr channel
        self._topic_of: dict[int, str] = {}  # channel id -> ROS topic (read by the server's thread)
        self._types: dict[str, str] = {}
        self._skipped: set[str] = set()  # topics whose type has no definition here, warned about once
        self._derived: dict[str, Channel] = {}  # RewardVector topic -> its JSON tasks channel
        self._transforms = FrameTransformsChannel(TRANSFORMS)
        self._watchers: dict[int, set[int]] = defaultdict(set)  # channel id -> subscribed client ids
        self._latched: dict[str, bytes] = {}  # transient-local topics: the last message, for later clients
        self._forwarding: dict[str, Subscription] = {}
        self._pending: queue.SimpleQueue[int] = queue.SimpleQueue()  # channel ids whose watchers changed
        self._replays: queue.SimpleQueue[tuple[int, int]] = queue.SimpleQueue()  # (client, channel) to send latched
        self.counts: dict[str, int] = defaultdict(int)
        try:
            self.server = foxglove.start_server(name=f"tdec {self.get_fully_qualified_name()}", host=p["host"],
                                                port=p["port"], server_listener=self)
        except RuntimeError as err:
            raise StartupError(f"view: cannot serve on {p['host']}:{p['port']}: {err}") from None
        wall_timer(self, _DISCOVERY_PERIOD_S, self._discover)
        wall_timer(self, _PENDING_PERIOD_S, self._follow_watchers)
        self._discover()
        self.get_logger().info(f"serving the graph to Foxglove on ws://{p['host']}:{self.server.port} "
                               f"(Open connection -> Foxglove WebSocket)")

    # -- the Foxglove server's callbacks (its own thread): queue, the node thread subscribes --------------

    def on_subscribe(self, client: foxglove.websocket.Client, channel: foxglove.websocket.ChannelView) -> None:
        self._watchers[channel.id].add(client.id)
        self._pending.put(channel.id)
        self._replays.put((client.id, channel.id))  # from the node thread: this callback runs before the server
        # has registered the client's sink with the channel, so a message logged here can be dropped


    def on_unsubscribe(self, client: foxglove.websocket.Client, channel: foxglove.websocket.ChannelView) -> None:
        self._watchers[channel.id].discard(client.id)
        self._pending.put(channel.id)

    # -- the node thread ----------------------------------------------------------------------------------

    def _discover(self) -> None:
        """Advertise every served topic that has appeared since the last call."""
        ns = self.get_namespace().rstrip("/")
        for name, types in self.get_topic_names_and_types():
            if name in self._channels or name in self._skipped or len(types) != 1 or not self.count_publishers(name):
                continue
            if not (name in self._wanted if self._wanted else name not in _EXCLUDED and
                    (not ns or name.startswith(ns + "/"))):
                continue
            try:
                message_class(types[0])
                definition = message_definition(types[0])
            except (ImportError, AttributeError, LookupError, ValueError) as err:
                self._skipped.add(name)
                self.get_logger().warning(f"not serving {name}: its type {types[0]} has no definition here ({err})")
                continue
            self._types[name] = types[0]
            channel = Channel(name, message_encoding="cdr", schema=Schema(name=types[0], encoding="ros2msg",
                                                                          data=definition.encode()))
            self._channels[name] = channel
            self._topic_of[channel.id()] = name
            if types[0] == REWARD_VECTOR:
                self._derived[name] = Channel(f"{name}/{TASKS}", schema=TASKS_SCHEMA)
            self.get_logger().info(f"advertising {name} [{types[0]}]")

    def _needed(self, topic: str) -> bool:
        """Whether a client watches a channel that this ROS topic feeds."""
        channels = [self._channels[topic], self._derived.get(topic)]
        if self._types[topic] == ODOMETRY:
            channels.append(self._transforms)
        return any(c is not None and self._watchers.get(c.id()) for c in channels)

    def _follow_watchers(self) -> None:
        """Subscribe to the topics that clients have started watching, drop those nobody watches any more, and
        send each new watcher of a latched topic its last message."""
        while True:
            try:
                client, channel = self._replays.get_nowait()
            except queue.Empty:
                break
            topic = self._topic_of.get(channel)
            latched = self._latched.get(topic)
            if latched is not None and client in self._watchers.get(channel, ()):
                self._channels[topic].log(latched, sink_id=client)
        changed = False
        while True:
            try:
                self._pending.get_nowait()
                changed = True
            except queue.Empty:
                break
        if not changed:
            return
        for topic in list(self._channels):
            needed = self._needed(topic)
            if needed and topic not in self._forwarding:
                self._subscribe(topic)
            elif not needed and topic in self._forwarding:
                self.destroy_subscription(self._forwarding.pop(topic))
                self.get_logger().info(f"no client watches {topic} any more: unsubscribed")
                self._latched.pop(topic, None)  # a new subscription gets the publisher's history again

    def _subscribe(self, topic: str) -> None:
        offers = self.get_publishers_info_by_topic(topic)
        if not offers:  # the QoS to ask for depends on the offers: try again when a publisher is back
            self._pending.put(-1)
            return
        qos = request_qos(offers)
        latched = qos.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL
        channel, tasks = self._channels[topic], self._derived.get(topic)
        odometry = self._types[topic] == ODOMETRY
        counts = self.counts

        def forward(data: bytes) -> None:
            now = time.time_ns()
            channel.log(data, log_time=now)
            counts[topic] += 1
            if latched:
                self._latched[topic] = data
            if tasks is not None and tasks.has_sinks():
                tasks.log(reward_fields(deserialize_message(data, RewardVector)), log_time=now)
            if odometry and self._transforms.has_sinks():
                transform = odometry_transform(deserialize_message(data, Odometry))
                self._transforms.log(FrameTransforms(transforms=[transform]), log_time=now)

        self._forwarding[topic] = self.create_subscription(message_class(self._types[topic]), topic, forward, qos,
                                                              raw=True)
        self.get_logger().info(f"a client watches {topic}: subscribed{' (latched)' * latched}")

    def close(self) -> None:
        """Stop serving and log what was forwarded."""
        self.server.stop()
        forwarded = ", ".join(f"{topic} {n}" for topic, n in sorted(self.counts.items()))
        self.get_logger().info(f"stopped serving; forwarded {forwarded or 'nothing (no client watched)'}")


def main(args: list[str] | None = None) -> None:
    exit_on_help(args, __doc__, PARAMETERS)
    init(args)
    view = create_node_or_exit(View)
    run_node(view, before_exit=view.close)


if __name__ == "__main__":
    main()
