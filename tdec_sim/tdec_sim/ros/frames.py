"""The world's frames as REP 105 reads them: odometry in the `world` frame, and its TF broadcaster.

Every position the world publishes is a world coordinate (the frame of the markers and of the
observations), so odometry says ``header.frame_id = "world"`` and ``child_frame_id =
"robot<i>/base_link"``. Holonomic robots are discs that never rotate (infinite moment of inertia), so
each base_link keeps the world's axes: orientation is the identity and the twist, which REP 105 gives
in the child frame, is the world-frame velocity. Differential-drive robots (``drive:=differential``)
have a heading: the orientation is that yaw, the twist is the planar velocity in base_link axes
(``linear.x`` forward; ``linear.y`` is zero unless a contact pushes the robot sideways) and
``angular.z`` the turn rate; TF's base_link transform carries the same yaw.

Covariances: the simulator's state is exact, but a zero covariance reads as "unknown" to some tools
and is singular to filters that invert it (robot_localization), so pose and twist carry a diagonal
variance of ``EXACT_VARIANCE`` (1e-9: a standard deviation of 0.03 mm, or 3e-5 rad) and zero
off-diagonal terms. The planar state (z, roll, pitch) is exactly zero and gets the same variance.

TF (where ``tf2_msgs`` is installed, i.e. on a full ROS 2 install): ``/tf`` carries ``world ->
robot<i>/base_link`` for every robot whenever odometry is published, and ``/tf_static`` (latched)
``world -> robot<i>/odom``, an identity: a perfect simulator's odometry never drifts, so each robot's
odom frame stays the world frame, for stacks (nav2) that look ``robot<i>/odom`` up. In the walls
world (``laser=True``) ``/tf_static`` also carries ``robot<i>/base_link -> robot<i>/base_scan``, an
identity: the laser sits at the robot's centre, where the scan's beams start. ``tf2_msgs`` is
not installable from PyPI: there the broadcaster is off and says so once.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from tdec_sim.ros.plumbing import TF, TF_QOS, TF_STATIC, TF_STATIC_QOS, WORLD_FRAME, base_link

EXACT_VARIANCE = 1e-9
_COVARIANCE = tuple(EXACT_VARIANCE if r == c else 0.0 for r in range(6) for c in range(6))


def base_scan(robot_id: int) -> str:
    """Robot ``robot_id``'s laser frame (REP 105 / TurtleBot naming), at its base_link: what its LaserScan says."""
    return f"robot{robot_id}/base_scan"


def odom_frame(robot_id: int) -> str:
    return f"robot{robot_id}/odom"


def yaw_quaternion(yaw: float) -> Quaternion:
    return Quaternion(z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def odometry(robot_id: int, stamp: Time, position: np.ndarray, velocity: np.ndarray, heading: float = 0.0,
             turn_rate: float = 0.0) -> Odometry:
    """Robot ``robot_id``'s state as ``nav_msgs/Odometry`` in the world frame (see the module docstring).

    ``velocity`` is world-frame; the twist is published in base_link axes, rotated by ``heading``.
    """
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = base_link(robot_id)
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(position[0]), float(position[1])
    msg.pose.pose.orientation = yaw_quaternion(float(heading))
    msg.pose.covariance = _COVARIANCE
    c, s = math.cos(heading), math.sin(heading)
    msg.twist.twist.linear.x = float(c * velocity[0] + s * velocity[1])
    msg.twist.twist.linear.y = float(-s * velocity[0] + c * velocity[1])
    msg.twist.twist.angular.z = float(turn_rate)
    msg.twist.covariance = _COVARIANCE
    return msg


def _tf_message_type() -> type | None:
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


class TfBroadcaster:
    """``/tf`` (world -> robot<i>/base_link) and latched ``/tf_static`` (world -> robot<i>/odom).

    ``message_type`` is ``tf2_msgs/TFMessage`` (looked up when not given); without it the
    broadcaster is disabled. Any class with a ``transforms`` list works, which is how it is tested
    where tf2_msgs is not installable.
    """

    def __init__(self, node: Node, robot_ids: tuple[int, ...], message_type: type | None = None,
                 laser: bool = False) -> None:
        self.robot_ids = robot_ids
        self.laser = laser
        self.message_type = message_type if message_type is not None else _tf_message_type()
        self.enabled = self.message_type is not None
        self.static_sent = False
        if not self.enabled:
            node.get_logger().info("tf2_msgs is not installed: /tf and /tf_static are not published "
                                   "(odometry is in the world frame)")
            return
        self.tf_pub = node.create_publisher(self.message_type, TF, TF_QOS)
        self.static_pub = node.create_publisher(self.message_type, TF_STATIC, TF_STATIC_QOS)

    @staticmethod
    def transform(stamp: Time, parent: str, child: str, x: float = 0.0, y: float = 0.0,
                  yaw: float = 0.0) -> TransformStamped:
        t = TransformStamped()
        t.header.stamp = stamp
        t.header.frame_id = parent
        t.child_frame_id = child
        t.transform.translation.x, t.transform.translation.y = float(x), float(y)
        t.transform.rotation = yaw_quaternion(float(yaw))
        return t

    def static_message(self, stamp: Time) -> Any:
        lasers = [self.transform(stamp, base_link(rid), base_scan(rid)) for rid in self.robot_ids
                  ] if self.laser else []
        return self.message_type(transforms=[self.transform(stamp, WORLD_FRAME, odom_frame(rid))
                                             for rid in self.robot_ids] + lasers)

    def dynamic_message(self, stamp: Time, positions: np.ndarray, headings: np.ndarray | None = None) -> Any:
        yaws = np.zeros(len(self.robot_ids)) if headings is None else headings
        return self.message_type(transforms=[self.transform(stamp, WORLD_FRAME, base_link(rid), *positions[i], yaws[i])
                                             for i, rid in enumerate(self.robot_ids)])

    def publish(self, stamp: Time, positions: np.ndarray, headings: np.ndarray | None = None, send=None) -> None:
        """Each robot's transform; the static ones once (latched, so late listeners get them).

        ``send(publisher, msg)`` publishes (the world's ``PublishGuard.publish``, which never raises).
        """
        if not self.enabled:
            return
        send = send or (lambda publisher, msg: publisher.publish(msg) or True)
        if not self.static_sent:
            self.static_sent = send(self.static_pub, self.static_message(stamp)) is not False
        send(self.tf_pub, self.dynamic_message(stamp, positions, headings))
