"""The `view` node: the graph served to Foxglove over foxglove-sdk's WebSocket server, read by a real client.

The client speaks Foxglove's WebSocket protocol (``foxglove.sdk.v1``, the subprotocol foxglove-sdk 0.30 serves;
it refuses the older ``foxglove.websocket.v1``) with the `websockets` package: it reads the server's
advertisements, subscribes to channels, and decodes what arrives by the advertised schema (ROS 2 CDR for the
graph's topics, JSON for the per-task rewards, protobuf for Foxglove's transforms), as the Foxglove app does.
"""

from __future__ import annotations

import asyncio
import base64
import json
import re
import socket
import struct
import subprocess
import threading
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from nav_msgs.msg import OccupancyGrid, Odometry
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import LaserScan
from test_world_node import FakeAgents, world_args

from harness import Probe
from tdec_policy.ros.bag import message_class
from tdec_policy.ros.launching import executable_path
from tdec_policy.ros.view_node import TRANSFORMS

ROOT = Path(__file__).resolve().parent.parent
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # a binary server message: opcode, uint32 subscription id, uint64 log time, payload


class FoxgloveClient:
    """A Foxglove WebSocket client in a thread of its own: subscribes to ``topics`` as the server advertises them
    and keeps every message's payload, decoded by its channel's encoding."""

    def __init__(self, url: str, topics: set[str]) -> None:
        self.url, self.topics = url, topics
        self.channels: dict[str, dict] = {}  # every advertised channel, by topic
        self.received: dict[str, list] = defaultdict(list)
        self._classes: dict[str, type] = {}
        self.error: BaseException | None = None  # what ended the client early (shown when a wait times out)
        self.server_messages: list[dict] = []  # every JSON message of the server, in order
        self.subscribed: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, daemon=True)
        self._thread.start()

    def _main(self) -> None:
        try:
            asyncio.run(self._run())
        except BaseException as exc:  # kept for the test's message
            self.error = exc

    async def _run(self) -> None:
        subscriptions = self.subscribed
        async with websockets.connect(self.url, subprotocols=[SUBPROTOCOL], proxy=None, max_size=None) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            while not self._stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.1)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    message = json.loads(frame)
                    self.server_messages.append(message)
                    unknown = re.fullmatch(r"Unknown channel ID: (\d+)", message.get("message", ""))
                    if message["op"] == "status" and unknown:  # foxglove-sdk answers a subscription that races
                        # the channel's own advertisement so: subscribe again, as the app's reconnect would
                        channel = next(c for c in self.channels.values() if c["id"] == int(unknown.group(1)))
                        subscriptions[len(subscriptions) + 1] = channel["topic"]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": len(subscriptions), "channelId": channel["id"]}]}))
                    if message["op"] != "advertise":
                        continue
                    for channel in message["channels"]:
                        self.channels[channel["topic"]] = channel
                        if channel["topic"] in self.topics and channel["topic"] not in subscriptions.values():
                            subscriptions[len(subscriptions) + 1] = channel["topic"]
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": len(subscriptions), "channelId": channel["id"]}]}))
                elif frame[0] == MESSAGE_DATA:
                    subscription, _ = struct.unpack_from("<IQ", frame, 1)
                    topic = subscriptions[subscription]
                    self.received[topic].append(self._decode(self.channels[topic], frame[13:]))

    def _decode(self, channel: dict, payload: bytes) -> object:
        if channel["encoding"] == "json":
            return json.loads(payload)
        if channel["encoding"] == "cdr":
            assert channel["schemaEncoding"] == "ros2msg"
            return deserialize_message(payload, message_class(channel["schemaName"]))
        assert channel["encoding"] == "protobuf"
        if channel["topic"] not in self._classes:
            pool = descriptor_pool.DescriptorPool()
            for file in descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"])).file:
                pool.Add(file)
            descriptor = pool.FindMessageTypeByName(channel["schemaName"])
            self._classes[channel["topic"]] = message_factory.GetMessageClass(descriptor)
        return self._classes[channel["topic"]].FromString(payload)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10)


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    yield p
    p.close()


def served_url(processes, view) -> str:
    match = re.search(r"serving the graph to Foxglove on (ws://\S+)", processes.log_of(view))
    return match.group(1) if match else ""


def test_a_foxglove_client_sees_the_robots_move_their_rewards_by_task_and_a_latched_map(processes, probe):
    FakeAgents(probe, 3, [0.6, 0.3])  # answers every observation: the world steps
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    grid = OccupancyGrid()
    grid.header.frame_id, grid.info.width, grid.info.height, grid.info.resolution = "world", 4, 2, 0.5
    grid.data = [0, 100, 0, -1, 100, 0, 0, 100]
    probe.node.create_publisher(OccupancyGrid, "/map", latched).publish(grid)  # once, as a walls world would
    scan = LaserScan(angle_min=-1.0, angle_max=1.0, angle_increment=1.0, range_max=2.0, ranges=[0.5, 1.0, 1.5])
    scan.header.frame_id = "robot1/base_link"
    scans = probe.node.create_publisher(LaserScan, "/robot1/scan", QoSProfile(depth=10))
    probe.node.create_timer(0.1, lambda: scans.publish(scan))
    view = processes.ros2_run("tdec_policy", "view", "--ros-args", "-p", "port:=0")
    probe.spin_until(lambda: served_url(processes, view), 60, "the view's server address")
    processes.ros2_run("tdec_sim", "world", *world_args("navigation.yaml", num_agents=3, odom_period=0.0,
                                                        episode_length=40))
    wanted = {"/robot1/odom", "/robot1/reward", "/robot1/reward/tasks", "/world/markers", TRANSFORMS, "/map",
              "/robot1/scan"}
    client = FoxgloveClient(served_url(processes, view), wanted)
    try:
        got = client.received
        try:
            probe.spin_until(lambda: all(len(got[t]) >= 20 for t in ("/robot1/odom", "/robot1/reward",
                                                                      "/robot1/reward/tasks", TRANSFORMS))
                             and all(got[t] for t in ("/world/markers", "/map", "/robot1/scan")), 120,
                             "messages on every watched channel")
        except AssertionError as timeout:
            raise AssertionError(f"{timeout}: got {({t: len(got[t]) for t in wanted})}, client error "
                                 f"{client.error!r}, subscribed {client.subscribed}, server said "
                                 f"{[m for m in client.server_messages if m['op'] != 'advertise']}") from None
        advertised = client.channels
        assert advertised["/robot1/odom"]["schemaName"] == "nav_msgs/msg/Odometry"
        assert advertised["/robot1/odom"]["schema"].startswith("# This represents an estimate of a position")
        assert advertised["/map"]["schemaName"] == "nav_msgs/msg/OccupancyGrid"
        assert advertised["/robot1/scan"]["schemaName"] == "sensor_msgs/msg/LaserScan"

        def travelled() -> float:
            positions = np.array([[o.pose.pose.position.x, o.pose.pose.position.y] for o in got["/robot1/odom"]])
            return float(np.ptp(positions, axis=0).max())

        # Robot 1 moves: its poses as the client receives them span more than 5 cm (the first 20 spanned 3 cm once,
        # at a slow start), waited on with a bound on a hang rather than judged on the first messages.
        probe.spin_until(lambda: travelled() > 0.05, 60, "robot 1 to move more than 5 cm in the client's poses")
        odometry: list[Odometry] = got["/robot1/odom"]
        by_step = {(r["episode"], r["step"]): r for r in got["/robot1/reward/tasks"]}
        matched = 0
        for reward in got["/robot1/reward"]:
            assert sum(reward.rewards) == pytest.approx(reward.total, abs=1e-9)
            tasks = by_step.get((reward.episode, reward.step))
            if tasks is not None:
                matched += 1
                assert [tasks[name] for name in reward.task_names] == list(reward.rewards)
                assert tasks["total"] == reward.total
                assert sum(tasks[name] for name in reward.task_names) == pytest.approx(tasks["total"], abs=1e-9)
        assert matched >= 10, "the per-task channel carries the RewardVectors' steps"
        transforms = [t for msg in got[TRANSFORMS] for t in msg.transforms if t.child_frame_id == "robot1/base_link"]
        assert transforms and transforms[-1].parent_frame_id == "world"
        assert {o.pose.pose.position.x for o in odometry} & {t.translation.x for t in transforms}, \
            "the transforms are the odometry's poses"
        assert got["/world/markers"][0].markers, "the world's robot and target markers"
        assert list(got["/map"][0].data) == list(grid.data) and got["/robot1/scan"][0].ranges[2] == pytest.approx(1.5)
        layout = json.loads((ROOT / "tdec_policy" / "config" / "foxglove_layout.json").read_text())["configById"]
        plotted = {path["value"].split(".")[0] for panel in layout.values() for path in panel.get("paths", [])}
        shown = set(layout["3D!world"]["topics"])
        assert plotted | (shown - {"/robot2/scan", "/robot3/scan"}) <= set(advertised), "the layout names served topics"
    finally:
        client.close()

    later = FoxgloveClient(served_url(processes, view), {"/map"})  # the map was published once, long before
    try:
        probe.spin_until(lambda: bool(later.received["/map"]), 30, "the latched map for a client that came later")
        assert list(later.received["/map"][0].data) == list(grid.data)
    finally:
        later.close()
    processes.stop(view)
    assert re.search(r"forwarded .*/robot1/odom \d+", processes.log_of(view)), "the view says what it forwarded"


def test_the_view_refuses_a_port_in_use_or_out_of_range_in_one_line(ros_domain: int):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        for value, expected in ((port, f"view: cannot serve on 127.0.0.1:{port}"),
                                (70000, "parameter port:=70000 is not allowed (allowed: 0..65535)")):
            result = subprocess.run([str(executable_path("tdec_policy", "view")), "--ros-args", "-p",
                                     f"port:={value}"], capture_output=True, text=True, timeout=120)
            lines = [line for line in (result.stdout + result.stderr).splitlines()
                     if line.strip() and "RTPS_TRANSPORT_SHM" not in line]
            assert result.returncode == 2 and len(lines) == 1 and expected in lines[0], lines
