"""A separate OS process that publishes tdec messages once a subscriber is matched (for delivery tests).

Usage: python cross_process_publisher.py {reward|weights} COUNT [FLOATS_PER_TENSOR]
"""

from __future__ import annotations

import array
import sys
import time

import rclpy
from rclpy.duration import Duration

from tdec_msgs.msg import ActorWeights, RewardVector, Tensor
from tdec_sim.ros.plumbing import TRAINING_QOS, WEIGHTS_QOS


def reward(i: int) -> RewardVector:
    msg = RewardVector(robot_id=2, episode=i // 50, step=i % 50, task_names=["target1", "target2", "target3"])
    msg.rewards = array.array("d", [-0.5 * i, 0.25, -1.0])
    msg.total = float(sum(msg.rewards))
    msg.done = i % 50 == 49
    return msg


def weights(i: int, floats: int) -> ActorWeights:
    msg = ActorWeights(robot_id=1, version=i + 1, algo="madpg_tdec", obs_dim=26, act_dim=2, hidden_sizes=[64, 64])
    msg.tensors = [Tensor(name=f"layer{k}.weight", shape=[floats], data=array.array("f", [float(i + k)] * floats))
                   for k in range(3)]
    return msg


def main() -> None:
    kind, count = sys.argv[1], int(sys.argv[2])
    floats = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    rclpy.init()
    node = rclpy.create_node("cross_process_publisher")
    if kind == "reward":
        pub = node.create_publisher(RewardVector, "/robot2/reward", TRAINING_QOS)
        make = reward
    else:
        pub = node.create_publisher(ActorWeights, "/robot1/actor_weights", WEIGHTS_QOS)
        make = lambda i: weights(i, floats)  # noqa: E731
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            raise SystemExit("no subscriber matched within 30 s")
        time.sleep(0.01)
    for i in range(count):
        pub.publish(make(i))
    if not pub.wait_for_all_acked(Duration(seconds=20)):
        raise SystemExit("not every message was acknowledged")
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
