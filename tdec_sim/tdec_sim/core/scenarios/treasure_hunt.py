"""Simulation A of the paper: two agents hunting two treasures on a grid (tabular-friendly).

Rewards, eq. (36), per agent and step, evaluated after the move:
``r_target_k = +5`` if the agent stands on target k's cell, else ``-1``; ``r_penalty = -1`` if
its move was blocked by a wall or by the other agent, else 0. Decomposition used for training:
``r_k = r_target_k + 0.5 * r_penalty`` (tasks "target1", "target2"), so the holistic reward
``r_1 + r_2`` is exactly eq. (36).

Team decisions where the paper is silent:

* Targets are fixed cells (default (1, G-2) and (G-2, 1), i.e. (1, 4) and (4, 1) on the 6 x 6
  grid): the paper's observation holds only the two agent positions, so random targets would
  make the task unobservable.
* Agents spawn on two random distinct cells that are not targets.
* Moves are simultaneous. A move off the grid is blocked. Two moves into the same cell, or a
  swap of cells, block both movers; moving into the cell of an agent that stays (waiting or
  itself blocked by a wall) blocks the mover only. Following an agent that moves away is
  allowed. Every blocked mover gets ``r_penalty = -1``; waiting is never penalised.
* Success: both agents stand on the two targets at once. By default the episode runs its
  ``max_steps`` (20) steps and success is judged at the last one (the treasures found and
  held), because eq. (36) pays +5 per step on a target: stopping at the first success would make
  one agent parked on a target (+2 per step for the team) worth more than succeeding (+8 once),
  so the return-maximising team would avoid success. ``terminate_on_success=True`` restores
  the stop, for experiments that want it.
* Coordinates: cell (x, y), x to the right, y up; action 0 up (+y), 1 down (-y), 2 left (-x),
  3 right (+x), 4 wait. ``snapshot()`` maps cell centres to metres, the grid centred on the
  origin, one step taking 1 s.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from tdec_sim.core.scenarios.base import (
    TASK_NAMES_KEY,
    StepResult,
    TaskDecomposedEnv,
    WorldSnapshot,
    agent_name,
)

UP, DOWN, LEFT, RIGHT, WAIT = range(5)
MOVES = np.array([(0, 1), (0, -1), (-1, 0), (1, 0), (0, 0)], dtype=np.int64)
TARGET_REWARD = 5.0
MISS_REWARD = -1.0
BLOCKED_PENALTY = -1.0
PENALTY_SHARE = 0.5  # each of the two tasks carries half of r_penalty
STEP_SECONDS = 1.0


class TreasureHuntEnv(TaskDecomposedEnv):
    """Simulation A: 2 agents, 2 fixed targets on a ``grid_size`` x ``grid_size`` grid.

    Observation (float32, in [0, 1]): (own x, own y, other x, other y), each cell coordinate
    divided by ``grid_size - 1``. Action: Discrete(5), see the module docstring.
    ``state_index(agent)`` gives the exact tabular state (own cell, other cell).

    Reset options: ``agent_cells`` [[x1, y1], [x2, y2]], two distinct cells (targets allowed),
    replacing the random spawn; other keys are ignored.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "tdec_treasure_hunt", "render_modes": []}

    def __init__(
        self,
        grid_size: int = 6,
        max_steps: int = 20,
        num_agents: int = 2,
        targets: Sequence[Sequence[int]] | None = None,
        terminate_on_success: bool = False,
        cell_size: float = 1.0,
        render_mode: str | None = None,
    ) -> None:
        if num_agents != 2:
            raise ValueError(f"treasure_hunt has exactly 2 agents, not {num_agents}")
        if grid_size < 2 or max_steps < 1 or cell_size <= 0.0:
            raise ValueError("grid_size must be >= 2, max_steps >= 1 and cell_size > 0")
        if render_mode is not None:
            raise ValueError("tdec worlds render through ROS markers or snapshot(); render_mode must be None")
        self.render_mode = render_mode
        self.grid_size = grid_size
        self.max_steps = max_steps
        self.terminate_on_success = terminate_on_success
        self.cell_size = cell_size
        if targets is None:
            targets = ((1, grid_size - 2), (grid_size - 2, 1))
        self.targets = np.array(targets, dtype=np.int64)
        if self.targets.shape != (2, 2) or not self._on_grid(self.targets).all():
            raise ValueError(f"targets must be two cells of the {grid_size} x {grid_size} grid")
        if (self.targets[0] == self.targets[1]).all():
            raise ValueError("the two targets must be different cells")
        self.possible_agents = [agent_name(1), agent_name(2)]
        self.agents = []
        self.task_names = ("target1", "target2")
        self._observation_spaces = {a: spaces.Box(0.0, 1.0, (4,), np.float32) for a in self.possible_agents}
        self._action_spaces = {a: spaces.Discrete(5) for a in self.possible_agents}
        target_ids = set(self._cell_ids(self.targets).tolist())
        self._free_cells = np.array([c for c in range(grid_size * grid_size) if c not in target_ids])
        self._rng = np.random.default_rng()
        self._cells: np.ndarray | None = None
        self._previous = np.zeros((2, 2), dtype=np.int64)
        self._steps = 0

    @property
    def num_states(self) -> int:
        """Number of tabular states: (own cell, other cell) pairs, G^2 * G^2."""
        return self.grid_size**4

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    def observation_layout(self) -> list[tuple[str, int]]:
        return [("own_cell", 2), ("other_cell", 2)]

    def _on_grid(self, cells: np.ndarray) -> np.ndarray:
        return ((cells >= 0) & (cells < self.grid_size)).all(axis=-1)

    def _cell_ids(self, cells: np.ndarray) -> np.ndarray:
        """Row-major cell index y * G + x."""
        return cells[..., 1] * self.grid_size + cells[..., 0]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        if "agent_cells" in options:
            cells = np.array(options["agent_cells"], dtype=np.int64)
            if cells.shape != (2, 2) or not self._on_grid(cells).all() or (cells[0] == cells[1]).all():
                raise ValueError("reset option 'agent_cells' must be two distinct cells of the grid")
        else:
            ids = self._rng.choice(self._free_cells, size=2, replace=False)
            cells = np.stack([ids % self.grid_size, ids // self.grid_size], axis=1)
        self._cells = cells
        self._previous = cells.copy()
        self._steps = 0
        self.agents = list(self.possible_agents)
        obs = self._observe()
        return (
            dict(zip(self.possible_agents, obs, strict=True)),
            {a: {TASK_NAMES_KEY: self.task_names} for a in self.possible_agents},
        )

    def step(self, actions: dict[str, int]) -> StepResult:
        self._require_episode()
        chosen = np.array([operator.index(actions[a]) for a in self.possible_agents], dtype=np.int64)
        if ((chosen < 0) | (chosen > WAIT)).any():
            raise ValueError(f"actions must be in 0..4, got {chosen.tolist()}")
        cells = self._cells
        desired = cells + MOVES[chosen]
        inside = self._on_grid(desired)
        moving = (chosen != WAIT) & inside
        wall_blocked = (chosen != WAIT) & ~inside
        desired[~moving] = cells[~moving]
        same_cell = bool((desired[0] == desired[1]).all())
        swap = bool(moving.all() and (desired[0] == cells[1]).all() and (desired[1] == cells[0]).all())
        agent_blocked = moving if same_cell or swap else np.zeros(2, dtype=bool)
        self._previous = cells
        self._cells = np.where((moving & ~agent_blocked)[:, None], desired, cells)
        self._steps += 1

        penalty = np.where(wall_blocked | agent_blocked, BLOCKED_PENALTY, 0.0)
        on_target = (self._cells[:, None, :] == self.targets[None, :, :]).all(axis=2)  # [agent, target]
        vectors = np.where(on_target, TARGET_REWARD, MISS_REWARD) + PENALTY_SHARE * penalty[:, None]
        success = bool(on_target.any(axis=0).all())
        terminated = success and self.terminate_on_success
        truncated = self._steps >= self.max_steps and not terminated
        return self._pack(self._observe(), vectors, agent_blocked.astype(np.int64), success, terminated, truncated)

    def _observe(self) -> np.ndarray:
        """[own x, own y, other x, other y] / (G - 1) for each agent, as float32."""
        scaled = self._cells.astype(np.float32) / np.float32(self.grid_size - 1)
        return np.concatenate([scaled, scaled[::-1]], axis=1)

    def state_index(self, agent: str) -> int:
        """Tabular state of ``agent``: own_cell * G^2 + other_cell, in 0 .. G^4 - 1."""
        if self._cells is None:
            raise RuntimeError("no episode yet: call reset() first")
        i = self.possible_agents.index(agent)
        ids = self._cell_ids(self._cells)
        return int(ids[i] * self.grid_size**2 + ids[1 - i])

    def snapshot(self) -> WorldSnapshot:
        if self._cells is None:
            raise RuntimeError("no episode yet: call reset() first")
        centre = (self.grid_size - 1) / 2.0
        return WorldSnapshot(
            robot_positions=(self._cells - centre) * self.cell_size,
            robot_velocities=(self._cells - self._previous) * (self.cell_size / STEP_SECONDS),
            robot_radius=0.35 * self.cell_size,
            target_positions=(self.targets - centre) * self.cell_size,
            target_velocities=np.zeros((2, 2)),
            target_radius=0.45 * self.cell_size,
            half_extent=0.5 * self.grid_size * self.cell_size,
            time=self._steps * STEP_SECONDS,
        )
