"""The ROS-free worlds of the paper's section V, by name: ``make_env("navigation", num_agents=3)``.

* ``treasure_hunt`` -- simulation A, 2 agents on a grid, Discrete(5) actions (``TreasureHuntEnv``).
* ``navigation`` -- simulation B, N robots and N static targets, force actions (``NavigationEnv``).
* ``dynamic_targets`` -- simulation C, N robots and N bouncing targets (``DynamicTargetsEnv``).
* ``obstacles`` -- beyond the paper: N robots and M targets among walls from a map, with a laser scan
  (``ObstacleEnv``).

Nothing here imports rclpy; the ROS world node wraps these classes.
"""

from __future__ import annotations

import inspect
from typing import Any

from tdec_sim.core.errors import ScenarioError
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
from tdec_sim.core.scenarios.obstacles import ObstacleEnv
from tdec_sim.core.scenarios.treasure_hunt import TreasureHuntEnv

SCENARIOS: dict[str, type[TaskDecomposedEnv]] = {
    "treasure_hunt": TreasureHuntEnv,
    "navigation": NavigationEnv,
    "dynamic_targets": DynamicTargetsEnv,
    "obstacles": ObstacleEnv,
}


def scenario_parameters(name: str) -> list[str]:
    """The constructor parameters scenario ``name`` accepts (those of its class and its bases)."""
    params: list[str] = []
    for cls in SCENARIOS[name].__mro__:
        if cls is object or "__init__" not in vars(cls):
            continue
        for p in inspect.signature(cls.__init__).parameters.values():
            if p.name != "self" and p.kind is p.POSITIONAL_OR_KEYWORD and p.name not in params:
                params.append(p.name)
        if not any(p.kind is p.VAR_KEYWORD for p in inspect.signature(cls.__init__).parameters.values()):
            break
    return params


def make_env(name: str, **kwargs: Any) -> TaskDecomposedEnv:
    """A fresh scenario; ``kwargs`` are constructor parameters of its class (``None`` keeps a default).

    The scenario validates them: an unknown name, an argument it does not take or a value it refuses is a
    ``ScenarioError`` (a ``ValueError``) that says what is accepted, so the world node, ``tdec train`` and the
    trainer need no rules of their own.
    """
    try:
        cls = SCENARIOS[name]
    except (KeyError, TypeError):
        raise ScenarioError(f"unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}") from None
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    accepted = scenario_parameters(name)
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ScenarioError(f"scenario {name} does not take {', '.join(unknown)}; it takes {', '.join(accepted)}")
    try:
        return cls(**kwargs)
    except ScenarioError:
        raise
    except (ValueError, TypeError) as err:  # the constructor's own checks (a TypeError: a value of the wrong type)
        raise ScenarioError(f"scenario {name}: {err}") from err


__all__ = [
    "COLLISIONS_KEY",
    "REWARD_VECTOR_KEY",
    "SCENARIOS",
    "SUCCESS_KEY",
    "TASK_NAMES_KEY",
    "DynamicTargetsEnv",
    "NavigationEnv",
    "ObstacleEnv",
    "ScenarioError",
    "TaskDecomposedEnv",
    "TreasureHuntEnv",
    "WorldSnapshot",
    "agent_name",
    "make_env",
    "scenario_parameters",
]
