"""An observer in its own process: records the policy version of every Action on one topic.

Usage: python action_observer.py TOPIC OUT_JSON

Every 0.1 s it writes {"publishers": matched publishers, "versions": [policy_version, ...]} to
OUT_JSON. A fresh process, for tests that need a participant created after a network interface came
up: Fast DDS announces the interfaces a process had when it created its first participant.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import rclpy

from tdec_msgs.msg import Action
from tdec_sim.ros.plumbing import TRAINING_QOS


def main() -> None:
    topic, out = sys.argv[1], Path(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("action_observer")
    versions: list[int] = []
    sub = node.create_subscription(Action, topic, lambda msg: versions.append(msg.policy_version), TRAINING_QOS)

    def report() -> None:
        tmp = out.with_suffix(".tmp")
        tmp.write_text(json.dumps({"publishers": sub.get_publisher_count(), "versions": versions}))
        tmp.replace(out)

    node.create_timer(0.1, report)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        report()


if __name__ == "__main__":
    main()
