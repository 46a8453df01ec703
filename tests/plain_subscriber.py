"""A bystander in its own process: subscribes one topic the way `ros2 topic echo` does and counts.

Usage: python plain_subscriber.py TOPIC {observation|reward|action} COUNT_FILE

Reliable, KEEP_LAST depth 10 (echo's defaults). Every 0.1 s it writes the number of messages
received so far to COUNT_FILE, so a test can see it receive, stop it (SIGSTOP) and see it
receive again after SIGCONT.
"""

from __future__ import annotations

import sys
from pathlib import Path

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy

from tdec_msgs.msg import Action, Observation, RewardVector

TYPES = {"observation": Observation, "reward": RewardVector, "action": Action}


def main() -> None:
    topic, kind, out = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node("plain_subscriber")
    received = [0]

    def on_message(_msg) -> None:
        received[0] += 1

    def report() -> None:
        tmp = out.with_suffix(".tmp")
        tmp.write_text(str(received[0]))
        tmp.replace(out)

    node.create_subscription(TYPES[kind], topic, on_message, QoSProfile(depth=10,
                                                                       reliability=ReliabilityPolicy.RELIABLE))
    node.create_timer(0.1, report)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        report()


if __name__ == "__main__":
    main()
