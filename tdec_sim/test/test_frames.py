"""The world's TF broadcaster, with a stand-in for tf2_msgs/TFMessage (tf2_msgs is not installable here).

What is tested without DDS: which transforms /tf and /tf_static carry, their frames, stamps and
translations, that the static ones go out once, and that without tf2_msgs the broadcaster is off.
Over DDS on a full install the same messages go to /tf and /tf_static with tf2_ros's QoS.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from builtin_interfaces.msg import Time

from tdec_sim.ros.frames import TfBroadcaster, odometry
from tdec_sim.ros.plumbing import TF, TF_QOS, TF_STATIC, TF_STATIC_QOS


@dataclass
class StandInTFMessage:
    """tf2_msgs/TFMessage's one field: ``geometry_msgs/TransformStamped[] transforms``."""

    transforms: list = field(default_factory=list)


class FakeNode:
    def __init__(self) -> None:
        self.publishers: dict[str, list] = {}
        self.qos: dict[str, object] = {}
        self.logged: list[str] = []

    def create_publisher(self, msg_type, topic, qos):
        sent = self.publishers.setdefault(topic, [])
        self.qos[topic] = qos
        return type("Pub", (), {"publish": staticmethod(sent.append)})()

    def get_logger(self):
        return type("Log", (), {"info": staticmethod(self.logged.append)})()


def test_tf_carries_every_robot_in_the_world_frame_and_tf_static_the_odom_frames_once():
    node = FakeNode()
    tf = TfBroadcaster(node, (1, 2, 3), message_type=StandInTFMessage)
    assert tf.enabled and node.qos == {TF: TF_QOS, TF_STATIC: TF_STATIC_QOS}
    positions = np.array([[0.1, 0.2], [-0.3, 0.4], [0.5, -0.6]])
    for k in range(3):
        tf.publish(Time(sec=k, nanosec=500), positions + k)
    static, dynamic = node.publishers[TF_STATIC], node.publishers[TF]
    assert len(static) == 1 and len(dynamic) == 3, "static transforms once (latched), dynamic ones every call"
    assert [(t.header.frame_id, t.child_frame_id) for t in static[0].transforms] == [
        ("world", f"robot{i}/odom") for i in (1, 2, 3)]
    assert all(t.transform.translation.x == t.transform.translation.y == 0.0 and t.transform.rotation.w == 1.0
               for t in static[0].transforms), "a perfect simulator's odom frame is the world frame"
    last = dynamic[-1].transforms
    assert [(t.header.frame_id, t.child_frame_id) for t in last] == [
        ("world", f"robot{i}/base_link") for i in (1, 2, 3)]
    assert all((t.header.stamp.sec, t.header.stamp.nanosec) == (2, 500) for t in last)
    np.testing.assert_allclose([[t.transform.translation.x, t.transform.translation.y] for t in last], positions + 2)
    assert all(t.transform.rotation.w == 1.0 for t in last), "robots never rotate"


def test_in_the_walls_world_tf_static_places_each_robots_laser_at_its_base_link():
    node = FakeNode()
    TfBroadcaster(node, (1, 2), message_type=StandInTFMessage, laser=True).publish(Time(), np.zeros((2, 2)))
    pairs = [(t.header.frame_id, t.child_frame_id) for t in node.publishers[TF_STATIC][0].transforms]
    assert pairs == [("world", "robot1/odom"), ("world", "robot2/odom"), ("robot1/base_link", "robot1/base_scan"),
                     ("robot2/base_link", "robot2/base_scan")]


def test_without_tf2_msgs_the_broadcaster_is_off_and_says_so(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "tf2_msgs", None)
    monkeypatch.setitem(sys.modules, "tf2_msgs.msg", None)
    node = FakeNode()
    tf = TfBroadcaster(node, (1,))
    tf.publish(Time(), np.zeros((1, 2)))
    assert not tf.enabled and node.publishers == {}
    assert "tf2_msgs is not installed" in node.logged[0]


def test_odometry_is_in_the_world_frame_with_the_tfs_child_frame():
    msg = odometry(2, Time(sec=3), np.array([0.25, -0.5]), np.array([1.0, 0.0]))
    assert (msg.header.frame_id, msg.child_frame_id) == ("world", "robot2/base_link")
    assert (msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.orientation.w) == (0.25, -0.5, 1.0)
    assert msg.twist.twist.linear.x == 1.0
