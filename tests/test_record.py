"""`ros2 run tdec_policy record` in its own process, its bags read back by independent readers.

The recorder must write what rosbag2 would: a metadata.yaml of version 9 and an MCAP file of the
ros2 profile that rosbags and mcap/mcap_ros2 read, with exact message counts, ros2msg schemas with
their dependencies, and chunks that stay readable when the recorder is killed.
"""

from __future__ import annotations

import signal
import struct
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from subprocess import Popen
from typing import Any

import pytest
import yaml
from ament_index_python.packages import get_package_share_directory
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rclpy.publisher import Publisher
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from std_msgs.msg import String

from harness import Probe
from tdec_msgs.msg import RewardVector
from tdec_policy.ros.bag import message_definition
from tdec_policy.ros.launching import ProcessGroup

DISCOVERY_TIMEOUT = 20.0
# The recorder rewrites metadata.yaml every 2 s; a count it shows is on disk in complete chunks.
REFRESH_TIMEOUT = 10.0
PAYLOAD = "x" * 1020  # ~1 KiB strings, so a few hundred messages span several 256 KiB chunks


@pytest.fixture
def probe(ros_domain: int) -> Iterator[Probe]:
    """This test process's node, on the test's domain, publishing what the recorder records."""
    p = Probe("record_test")
    yield p
    p.close()


def start_recorder(processes: ProcessGroup, bag: Path, *params: str) -> Popen:
    args = ["--ros-args", "-p", f"output:={bag}"]
    for param in params:
        args += ["-p", param]
    return processes.ros2_run("tdec_policy", "record", *args)


def bag_info(bag: Path) -> dict[str, Any]:
    """metadata.yaml's rosbag2_bagfile_information ({} before the recorder wrote it)."""
    try:
        return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except FileNotFoundError:
        return {}


def topic_counts(bag: Path) -> dict[str, int]:
    return {t["topic_metadata"]["name"]: t["message_count"]
            for t in bag_info(bag).get("topics_with_message_count", [])}


def wait_subscribed(probe: Probe, publishers: list[Publisher]) -> None:
    probe.spin_until(lambda: all(p.get_subscription_count() > 0 for p in publishers), DISCOVERY_TIMEOUT,
                     what="the recorder to subscribe to every publisher")


def stream_messages(path: Path) -> list[Message]:
    """The messages of every complete chunk, read front to back as a cut-off file must be read.

    mcap's StreamReader raises EndOfFile in a truncated record, or struct.error when the cut falls
    inside a record's header.
    """
    messages: list[Message] = []
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Message):
                    messages.append(record)
        except (EndOfFile, struct.error):
            pass
    return messages


def reward(step: int) -> RewardVector:
    return RewardVector(robot_id=1, episode=2, step=step, rewards=[float(step), -0.5 * step],
                        task_names=["target1", "target2"], total=0.5 * step)


def odometry(step: int) -> Odometry:
    msg = Odometry(child_frame_id="robot1/base_link")
    msg.header.frame_id = "robot1/odom"
    msg.header.stamp.sec = step
    msg.pose.pose.position.x = 0.25 * step
    return msg


def test_message_definition_appends_dependencies_like_rosbag2() -> None:
    """An unqualified same-package type (Pose) and a fixed array (float64[36]) resolve, depth first."""
    share = Path(get_package_share_directory("geometry_msgs")) / "msg"
    text = message_definition("geometry_msgs/msg/PoseWithCovariance")
    bar = "=" * 80
    assert text == (
        (share / "PoseWithCovariance.msg").read_text()
        + f"\n{bar}\nMSG: geometry_msgs/Pose\n" + (share / "Pose.msg").read_text()
        + f"\n{bar}\nMSG: geometry_msgs/Point\n" + (share / "Point.msg").read_text()
        + f"\n{bar}\nMSG: geometry_msgs/Quaternion\n" + (share / "Quaternion.msg").read_text())


def test_records_all_topics_exactly_and_closes_on_sigterm(processes: ProcessGroup, probe: Probe,
                                                          tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    recorder = start_recorder(processes, bag)
    probe.spin_until(lambda: bool(bag_info(bag)), DISCOVERY_TIMEOUT, what="the recorder to create its bag")
    # The topics appear after the recorder started, so its periodic discovery must find them.
    n = 400
    qos = QoSProfile(depth=n)  # reliable; deep enough that the publisher never drops unacknowledged ones
    rewards = probe.node.create_publisher(RewardVector, "/robot1/reward", qos)
    odom = probe.node.create_publisher(Odometry, "/robot1/odom", qos)
    chatter = probe.node.create_publisher(String, "/chatter", qos)
    wait_subscribed(probe, [rewards, odom, chatter])
    for step in range(n):
        rewards.publish(reward(step))
        odom.publish(odometry(step))
        chatter.publish(String(data=f"{step:04d}{PAYLOAD}"))
    expected = {"/robot1/reward": n, "/robot1/odom": n, "/chatter": n}
    probe.spin_until(lambda: topic_counts(bag) == expected, REFRESH_TIMEOUT, what=f"the bag to hold {expected}")

    assert processes.stop(recorder, signal.SIGTERM) == 0
    log = processes.log_of(recorder)
    assert f"/robot1/reward: {n} messages" in log and f"{3 * n} messages" in log

    info = bag_info(bag)
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["message_count"] == 3 * n and info["relative_file_paths"] == ["bag_0.mcap"]
    assert info["files"][0]["path"] == "bag_0.mcap" and info["files"][0]["message_count"] == 3 * n
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    topics = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
    assert set(topics) == set(expected)  # /rosout and /parameter_events are left out by default
    assert topics["/robot1/reward"]["type"] == "tdec_msgs/msg/RewardVector"
    assert topics["/robot1/odom"]["serialization_format"] == "cdr"
    assert topics["/chatter"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert topics["/chatter"]["type_description_hash"].startswith("RIHS01_")

    # rosbags: counts, types, and values decoded with the definitions stored in the bag.
    store = get_typestore(Stores.EMPTY)
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection in reader.connections:
            store.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        received = [(c.topic, store.deserialize_cdr(raw, c.msgtype)) for c, _, raw in reader.messages()]
    assert types == {"/robot1/reward": "tdec_msgs/msg/RewardVector", "/robot1/odom": "nav_msgs/msg/Odometry",
                     "/chatter": "std_msgs/msg/String"}
    assert Counter(topic for topic, _ in received) == expected
    decoded = [msg for topic, msg in received if topic == "/robot1/reward"]
    assert [m.step for m in decoded] == list(range(n))
    assert all(list(m.rewards) == [float(m.step), -0.5 * m.step] for m in decoded)
    assert all(m.task_names == ["target1", "target2"] and m.episode == 2 for m in decoded)

    # mcap + mcap_ros2: summary, ros2msg schemas with dependencies, cdr channels with QoS metadata.
    mcap_path = bag / "bag_0.mcap"
    with mcap_path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 3 * n
        schemas = {s.name: s for s in summary.schemas.values()}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        assert "\nMSG: std_msgs/Header\n" in schemas["tdec_msgs/msg/RewardVector"].data.decode()
        odom_schema = schemas["nav_msgs/msg/Odometry"].data.decode()
        assert "\nMSG: geometry_msgs/PoseWithCovariance\n" in odom_schema
        assert "\nMSG: builtin_interfaces/Time\n" in odom_schema
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            offered = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert offered[0]["durability"] == "volatile"
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        poses = [m.pose.pose.position.x
                 for _, _, _, m in reader.iter_decoded_messages(topics=["/robot1/odom"])]
    assert poses == [0.25 * step for step in range(n)]

    # Cut inside the last chunk: everything before it still reads.
    chunks = [r for r in StreamReader(str(mcap_path), emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) >= 2
    in_last_chunk = sum(isinstance(r, Message) for r in breakup_chunk(chunks[-1]))
    last = summary.chunk_indexes[-1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap_path.read_bytes()[:last.chunk_start_offset + last.chunk_length // 2])
    assert len(stream_messages(cut)) == 3 * n - in_last_chunk


def test_records_listed_topics_with_the_offered_qos(processes: ProcessGroup, probe: Probe, tmp_path: Path) -> None:
    """Only `topics` is recorded; best-effort and transient-local offers are matched, latched data kept."""
    latched = probe.node.create_publisher(
        String, "/config", QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(String(data="published before the recorder started"))
    sensor = probe.node.create_publisher(
        String, "/sensor", QoSProfile(depth=100, reliability=QoSReliabilityPolicy.BEST_EFFORT))
    ignored = probe.node.create_publisher(String, "/ignored", 10)
    bag = tmp_path / "listed"
    recorder = start_recorder(processes, bag, "topics:=[/config, sensor]")  # relative names resolve to /
    wait_subscribed(probe, [latched, sensor])
    for i in range(20):
        sensor.publish(String(data=f"sensor {i}"))
        ignored.publish(String(data=f"ignored {i}"))
    probe.spin_until(lambda: topic_counts(bag).get("/sensor", 0) > 0 and topic_counts(bag).get("/config") == 1,
               REFRESH_TIMEOUT, what="the latched and the best-effort message in the bag")
    assert ignored.get_subscription_count() == 0

    assert processes.stop(recorder, signal.SIGINT) == 0
    topics = {t["topic_metadata"]["name"]: t for t in bag_info(bag)["topics_with_message_count"]}
    assert set(topics) == {"/config", "/sensor"}
    assert topics["/config"]["message_count"] == 1 and 1 <= topics["/sensor"]["message_count"] <= 20
    assert topics["/config"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert topics["/sensor"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        config = [store.deserialize_cdr(raw, c.msgtype).data
                  for c, _, raw in reader.messages() if c.topic == "/config"]
    assert config == ["published before the recorder started"]


def test_killed_recorder_leaves_its_complete_chunks_readable(processes: ProcessGroup, probe: Probe,
                                                             tmp_path: Path) -> None:
    bag = tmp_path / "killed"
    chatter = probe.node.create_publisher(String, "/chatter", QoSProfile(depth=1000))
    recorder = start_recorder(processes, bag, "topics:=[/chatter]")
    wait_subscribed(probe, [chatter])
    sent = [String(data=f"{i:04d}{PAYLOAD}") for i in range(600)]
    for msg in sent[:400]:
        chatter.publish(msg)
    probe.spin_until(lambda: bag_info(bag).get("message_count") == 400, REFRESH_TIMEOUT,
               what="the first 400 messages on disk")
    for msg in sent[400:]:  # these are still in the chunk being filled, or in flight, when it dies
        chatter.publish(msg)

    assert processes.stop(recorder, signal.SIGKILL) == -signal.SIGKILL
    on_disk = bag_info(bag)["message_count"]  # metadata.yaml survives, describing flushed chunks
    messages = stream_messages(bag / "killed_0.mcap")
    assert 400 <= on_disk <= len(messages) <= len(sent)
    # Whole messages, in the order published (raw CDR as received: DDS pads it to 4 bytes).
    assert [deserialize_message(m.data, String).data for m in messages] == [m.data for m in sent[:len(messages)]]


def test_a_recorder_in_a_namespace_records_only_its_fleet(processes: ProcessGroup, probe: Probe, tmp_path: Path):
    bag = tmp_path / "fleet_bag"
    own = probe.node.create_publisher(String, "/fleet1/robot1/note", 10)
    other = probe.node.create_publisher(String, "/fleet2/robot1/note", 10)
    recorder = processes.ros2_run("tdec_policy", "record", "--ros-args", "-p", f"output:={bag}",
                                  "-r", "__ns:=/fleet1")
    wait_subscribed(probe, [own])
    for k in range(5):
        own.publish(String(data=str(k)))
        other.publish(String(data=str(k)))
    probe.spin_until(lambda: topic_counts(bag).get("/fleet1/robot1/note") == 5, REFRESH_TIMEOUT, "5 messages on disk")
    assert other.get_subscription_count() == 0, "another fleet's topic is not subscribed"
    assert processes.stop(recorder) == 0
    assert set(topic_counts(bag)) == {"/fleet1/robot1/note"}
