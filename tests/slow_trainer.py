"""The trainer node, slowed down: every observation, action and reward callback first sleeps.

Usage: python slow_trainer.py SECONDS_PER_MESSAGE [trainer arguments...]

Stands in for a trainer on a slower machine (or a bigger network): with the world's default flow
control it must still lose nothing.
"""

from __future__ import annotations

import sys
import time

from tdec_policy.ros import trainer_node


def slowed(callback):
    def wrapper(self, *fleet_and_msg) -> None:
        time.sleep(delay)
        callback(self, *fleet_and_msg)
    return wrapper


if __name__ == "__main__":
    delay = float(sys.argv[1])
    for name in ("_on_observation", "_on_action", "_on_reward"):
        setattr(trainer_node.TrainerNode, name, slowed(getattr(trainer_node.TrainerNode, name)))
    trainer_node.main([sys.argv[0], *sys.argv[2:]])
