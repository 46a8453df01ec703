"""The assign-and-steer law, below the learners and the evaluator that use it.

A robot rebuilds every robot's and target's position relative to itself from its observation,
solves the robot-to-target assignment of least total distance (Hungarian method), and steers to its
target with a PD force ``kp (T - A) + kd (v_T - v)``. ``tdec reference --policy steer`` is this law
(``reference.py``), and a residual mappo policy's hold term uses its gains (``algos/ppo.py``).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

STEER_KP, STEER_KD = 3.0, 1.5  # the PD gains of the steering law (also a residual mappo policy's hold term)


def observation_fields(layout: list[tuple[str, int]], obs: np.ndarray) -> dict[str, np.ndarray]:
    """One robot's observation [D] split into the layout's named blocks, each as (x, y) rows [K, 2]."""
    out, start = {}, 0
    for name, size in layout:
        out[name] = obs[start:start + size].reshape(-1, 2)
        start += size
    return out


def assignment(robot: int, obs: np.ndarray, layout: list[tuple[str, int]]) -> np.ndarray:
    """Target of every robot (index by robot id), as robot ``robot`` computes it from its observation."""
    f = observation_fields(layout, obs)
    others = f["other_robot_relative_positions"]
    robots = np.insert(others, robot, np.zeros(2), axis=0)  # every robot relative to this one, by id
    cost = np.linalg.norm(robots[:, None, :] - f["target_relative_positions"][None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    target = np.full(len(robots), -1)
    target[rows] = cols
    return target


def steer_to(f: dict[str, np.ndarray], k: int, kp: float = STEER_KP, kd: float = STEER_KD) -> np.ndarray:
    """The PD action [2] towards target ``k`` of a robot's :func:`observation_fields` ``f``."""
    target_velocity = f["target_velocities"][k] if "target_velocities" in f else np.zeros(2)
    force = kp * f["target_relative_positions"][k] + kd * (target_velocity - f["own_velocity"][0])
    return np.clip(force, -1.0, 1.0)
