"""The ROS-free worlds of the paper's section V, by name: ``make_env("navigation", num_agents=3)``.

* ``treasure_hunt`` -- simulation A, 2 agents on a grid, Discrete(5) actions (``TreasureHuntEnv``).
* ``navigation`` -- simulation B, N robots and N static targets, force actions (``NavigationEnv``).
* ``dynamic_targets`` -- simulation C, N robots and N bouncing targets (``DynamicTargetsEnv``).

Nothing here imports rclpy; the ROS world node wraps these classes.
"""

from __future__ import annotations

from typing import Any

from tdec_sim.core.scenarios.base import (
    COLLISIONS_KEY,
    REWARD_VECTOR_KEY,
    SUCCESS_KEY,
    TASK_NAMES_KEY,
    TaskDecomposedEnv,
    WorldSnapshot,
    agent_name,
)
from tdec_sim.core.scenarios.dynamic_targets import DynamicTargetsEnv
from tdec_sim.core.scenarios.navigation import NavigationEnv
from tdec_sim.core.scenarios.treasure_hunt import TreasureHuntEnv

SCENARIOS: dict[str, type[TaskDecomposedEnv]] = {
    "treasure_hunt": TreasureHuntEnv,
    "navigation": NavigationEnv,
    "dynamic_targets": DynamicTargetsEnv,
}


def make_env(name: str, **kwargs: Any) -> TaskDecomposedEnv:
    """A fresh scenario; ``kwargs`` are the constructor parameters of its class."""
    try:
        cls = SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}") from None
    return cls(**kwargs)


__all__ = [
    "COLLISIONS_KEY",
    "REWARD_VECTOR_KEY",
    "SCENARIOS",
    "SUCCESS_KEY",
    "TASK_NAMES_KEY",
    "DynamicTargetsEnv",
    "NavigationEnv",
    "TaskDecomposedEnv",
    "TreasureHuntEnv",
    "WorldSnapshot",
    "agent_name",
    "make_env",
]
