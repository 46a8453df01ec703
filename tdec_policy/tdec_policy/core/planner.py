"""Team controllers for the world with walls (O, ``obstacles``): the baseline a learned team has to beat.

Both read privileged state, as a robot with the map and localisation (and its team's poses over the
network) has it: every robot's position and velocity, the map, and each target's free-space distance
field (``ObstacleEnv.distance_fields``).

* :class:`Planner` (``tdec reference --policy plan``), what a robotics engineer would write: every
  step, the robot-to-target assignment of least total path length (Hungarian method on the free-space
  distances); a global path down the assigned target's distance field (the field's steepest descent,
  which bends round every wall); local avoidance between robots, and of walls close by, with ORCA
  (RVO2 through ``pyrvo``): each robot's preferred velocity points down its path at ``speed`` m/s,
  slowing within ``speed * slow_time`` metres of its target, ORCA returns the nearest velocity
  that avoids the others, and the robot's dynamics turn that velocity into B's force action
  (``HolonomicDynamics.action_for``: the force that reaches it in one step, clipped).
* :class:`WallBlindSteer` (``--policy steer``): today's assign-and-steer controller, blind to walls:
  the assignment on straight-line distances and the PD force towards the target in a straight line,
  so that the cost of walls to it is measured.
"""

from __future__ import annotations

import numpy as np
import pyrvo
from scipy.optimize import linear_sum_assignment

from tdec_policy.core.steering import STEER_KD, STEER_KP
from tdec_sim.core.scenarios.obstacles import ObstacleEnv


def assign(cost: np.ndarray) -> np.ndarray:
    """[N] target of each robot (-1: none, when robots outnumber targets) of least total ``cost`` [N, M]."""
    rows, cols = linear_sum_assignment(cost)
    target = np.full(cost.shape[0], -1)
    target[rows] = cols
    return target


class WallBlindSteer:
    """Assign and steer on straight lines (see the module docstring)."""

    def __init__(self, env: ObstacleEnv, kp: float = STEER_KP, kd: float = STEER_KD) -> None:
        self.env, self.kp, self.kd = env, kp, kd

    def reset(self) -> None:
        """Nothing to prepare: the controller keeps no state between steps."""

    def actions(self) -> np.ndarray:
        snap = self.env.snapshot()
        rel = snap.target_positions[None, :, :] - snap.robot_positions[:, None, :]  # [N, M, 2]
        target = assign(np.hypot(rel[..., 0], rel[..., 1]))
        force = -self.kd * snap.robot_velocities
        has = target >= 0
        force[has] += self.kp * rel[np.flatnonzero(has), target[has]]
        return np.clip(force, -1.0, 1.0)


class Planner:
    """Hungarian assignment on path lengths, paths down the distance fields, ORCA between robots.

    ``speed`` (m/s) is the cruising speed, ``slow_time`` (s) the time constant of the final approach
    (preferred speed ``min(speed, d / slow_time)``); ORCA looks ``time_horizon`` s ahead for robots and
    ``wall_horizon`` s for walls, treating robots as discs ``margin`` m larger than they are.
    """

    def __init__(self, env: ObstacleEnv, speed: float = 1.2, slow_time: float = 0.5, time_horizon: float = 1.5,
                 wall_horizon: float = 0.3, margin: float = 0.02, neighbour_distance: float = 2.0) -> None:
        self.env = env
        self.speed, self.slow_time = speed, slow_time
        self.time_horizon, self.wall_horizon = time_horizon, wall_horizon
        self.margin, self.neighbour_distance = margin, neighbour_distance
        self._sim: pyrvo.RVOSimulator | None = None
        self._walls_of: object = None
        self.target = np.zeros(0, dtype=np.intp)

    def reset(self) -> None:
        """A fresh ORCA simulator for the episode, holding the map's walls when the map changed."""
        env = self.env
        world = env.world
        if self._sim is None or self._walls_of is not world:
            sim = pyrvo.RVOSimulator(env.dt, self.neighbour_distance, env.num_robots, self.time_horizon,
                                     self.wall_horizon, env.robot_radius + self.margin, self.speed)
            for x0, y0, x1, y1 in world.rectangles.tolist():
                sim.add_obstacle([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])  # counter-clockwise, as RVO2 needs
            sim.process_obstacles()
            for p in env.snapshot().robot_positions.tolist():
                sim.add_agent((p[0], p[1]))
            self._sim, self._walls_of = sim, world

    def preferred_velocities(self) -> np.ndarray:
        """[N, 2]: each robot's velocity down its assigned target's field (zero without a target)."""
        distances, descent = self.env.robot_distances
        self.target = assign(distances)
        preferred = np.zeros((self.env.num_robots, 2))
        has = np.flatnonzero(self.target >= 0)
        k = self.target[has]
        speed = np.minimum(self.speed, distances[has, k] / self.slow_time)
        preferred[has] = descent[has, k] * speed[:, None]
        return preferred

    def actions(self) -> np.ndarray:
        snap = self.env.snapshot()
        preferred = self.preferred_velocities()
        sim = self._sim
        for i, (p, v, w) in enumerate(zip(snap.robot_positions.tolist(), snap.robot_velocities.tolist(),
                                          preferred.tolist(), strict=True)):
            sim.set_agent_position(i, (p[0], p[1]))
            sim.set_agent_velocity(i, (v[0], v[1]))
            sim.set_agent_pref_velocity(i, (w[0], w[1]))
        sim.do_step()
        chosen = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(self.env.num_robots)])
        return self.env.dynamics.action_for(snap.robot_velocities, chosen)

    def paths(self, step: float = 0.05, limit: int = 400) -> list[np.ndarray]:
        """Each robot's planned path to its assigned target (a polyline [L, 2] down the field; empty without one)."""
        snap = self.env.snapshot()
        fields = self.env.distance_fields
        out = []
        for i, k in enumerate(self.target.tolist()):
            if k < 0:
                out.append(np.zeros((0, 2)))
                continue
            point, line = snap.robot_positions[i].copy(), [snap.robot_positions[i].copy()]
            for _ in range(limit):
                distance, descent = fields.read(point[None, :])
                if distance[0, k] <= step:
                    break
                point = point + step * descent[0, k]
                line.append(point.copy())
            line.append(fields.targets[k].copy())
            out.append(np.array(line))
        return out
