"""What every tdec scenario shares: the reward-vector contract on top of PettingZoo's ParallelEnv.

A scenario is a PettingZoo ``ParallelEnv`` whose agents are named ``robot1`` .. ``robotN``.
Each step, every agent's ``infos[agent]`` carries its per-task reward vector under
``REWARD_VECTOR_KEY`` (a float64 array of length M, ordered as ``task_names``) and the task
names under ``TASK_NAMES_KEY``; the holistic reward returned in ``rewards[agent]`` is exactly
the sum of that vector. An environment that provides no vector is treated by the trainers as a
single task (M = 1) whose reward is the holistic one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pettingzoo import ParallelEnv

REWARD_VECTOR_KEY = "reward_vector"
TASK_NAMES_KEY = "task_names"
SUCCESS_KEY = "success"
COLLISIONS_KEY = "collisions"


def agent_name(robot_id: int) -> str:
    """The PettingZoo agent name of robot ``robot_id`` (1-based, as in the ROS namespaces)."""
    return f"robot{robot_id}"


@dataclass(frozen=True)
class WorldSnapshot:
    """Geometry of the world at one instant, for odometry, markers and tests (SI units, world frame)."""

    robot_positions: np.ndarray  # [N, 2]
    robot_velocities: np.ndarray  # [N, 2]
    robot_radius: float
    target_positions: np.ndarray  # [M, 2]
    target_velocities: np.ndarray  # [M, 2]
    target_radius: float
    half_extent: float  # walls at x, y = +-half_extent
    time: float  # simulated seconds since the episode began


class TaskDecomposedEnv(ParallelEnv):
    """ParallelEnv with a per-agent reward vector; subclasses set ``task_names`` and fill infos."""

    task_names: tuple[str, ...] = ()

    @property
    def num_tasks(self) -> int:
        return len(self.task_names)

    def snapshot(self) -> WorldSnapshot:
        """Current geometry; continuous scenarios implement it, the grid maps cells to metres."""
        raise NotImplementedError(f"{type(self).__name__} has no geometric snapshot")
