"""What every tdec scenario shares: the reward-vector contract on top of PettingZoo's ParallelEnv.

A scenario is a PettingZoo ``ParallelEnv`` whose agents are named ``robot1`` .. ``robotN``.
Each step, every agent's ``infos[agent]`` carries its per-task reward vector under
``REWARD_VECTOR_KEY`` (a float64 array of length M, ordered as ``task_names``) and the task
names under ``TASK_NAMES_KEY``; the holistic reward returned in ``rewards[agent]`` is exactly
the sum of that vector. An environment that provides no vector is treated by the trainers as a
single task (M = 1) whose reward is the holistic one.

Every tdec scenario also reports ``COLLISIONS_KEY`` (robot-robot contacts of that agent this
step) and ``SUCCESS_KEY`` (the team success condition evaluated at this step; on an episode's
last step it is the episode's success, which is what the success-rate tables count).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from pettingzoo import ParallelEnv

if TYPE_CHECKING:
    from tdec_sim.core.maps import OccupancyMap

REWARD_VECTOR_KEY = "reward_vector"
TASK_NAMES_KEY = "task_names"
SUCCESS_KEY = "success"
COLLISIONS_KEY = "collisions"

StepResult = tuple[
    dict[str, np.ndarray],
    dict[str, float],
    dict[str, bool],
    dict[str, bool],
    dict[str, dict[str, Any]],
]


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
    # Differential drive: headings [N] (rad) and turn rates [N] (rad/s); None: robots never rotate.
    robot_headings: np.ndarray | None = None
    robot_angular_velocities: np.ndarray | None = None
    # A world with walls (obstacles): the episode's map; everything in it that is not free is wall.
    occupancy: OccupancyMap | None = None


class TaskDecomposedEnv(ParallelEnv, ABC):
    """ParallelEnv with a per-agent reward vector; subclasses set ``task_names`` and call ``_pack``.

    ``_pack`` is the single place where the holistic reward is formed from the reward vectors,
    so "reward == sum of the vector" holds bit-exactly for every scenario.
    """

    task_names: tuple[str, ...] = ()
    max_steps: int

    @property
    def num_tasks(self) -> int:
        return len(self.task_names)

    @abstractmethod
    def snapshot(self) -> WorldSnapshot:
        """Current geometry in metres (the grid world maps its cells to metres)."""

    @abstractmethod
    def observation_layout(self) -> list[tuple[str, int]]:
        """Named consecutive segments of every agent's observation vector, sizes summing to its length."""

    def _pack(
        self,
        observations: np.ndarray,
        reward_vectors: np.ndarray,
        collisions: np.ndarray,
        success: bool,
        terminated: bool,
        truncated: bool,
    ) -> StepResult:
        """Turn stacked per-robot arrays into PettingZoo's per-agent dicts; ends the episode if done.

        ``observations`` [N, D] and ``reward_vectors`` [N, M] must be fresh arrays: the rows handed
        out are views, so reusing a buffer would rewrite transitions already stored by a learner.
        """
        names = self.possible_agents
        totals = np.add.reduce(reward_vectors, axis=1).tolist()  # ndarray.sum, without its Python wrapper
        task_names = self.task_names
        counts = collisions.tolist()
        obs = dict(zip(names, observations, strict=True))
        rewards = dict(zip(names, totals, strict=True))
        terminations = dict.fromkeys(names, terminated)
        truncations = dict.fromkeys(names, truncated)
        infos = {
            name: {
                REWARD_VECTOR_KEY: reward_vectors[i],
                TASK_NAMES_KEY: task_names,
                COLLISIONS_KEY: counts[i],
                SUCCESS_KEY: success,
            }
            for i, name in enumerate(names)
        }
        if terminated or truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _require_episode(self) -> None:
        """Stepping outside an episode is a caller bug; fail loudly rather than return stale data."""
        if not self.agents:
            raise RuntimeError(f"{type(self).__name__}: the episode is over or never began; call reset()")
