"""Team controllers for the world with walls (O, ``obstacles``): the baseline a learned team has to beat.

Both read privileged state, as a robot with the map and localisation (and its team's poses over the
network) has it: every robot's position and velocity, the map, and each target's free-space distance
field (``ObstacleEnv.distance_fields``).

* :class:`Planner` (``tdec reference --policy plan``), what a robotics engineer would write: every
  step, the robot-to-target assignment of least total path length (Hungarian method on the free-space
  distances); a global path down the assigned target's distance field (the field's steepest descent,
  which bends round every wall), on the planner's own fields whose walls are inflated by
  ``clearance`` more than the world's, so that paths keep ORCA's margin off corners instead of
  grazing them (a path at the world's inflation ran into ORCA's wall constraint at a corner and
  stalled there); two targets less than twice the success distance apart (less 2 cm) become one goal
  at their midpoint for one robot, since ORCA keeps two robots too far apart to stand on both; local
  avoidance between robots, and of walls close by, with ORCA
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
from tdec_sim.core.maps import DistanceFields, FreeSpace, MapError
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
    ``wall_horizon`` s for walls, treating robots as discs ``margin`` m larger than they are. Paths
    follow fields over the free space of a robot ``clearance`` m larger (a robot or target outside it,
    in a passage too narrow for that, goes by the world's own field).
    """

    def __init__(self, env: ObstacleEnv, speed: float = 1.2, slow_time: float = 0.5, time_horizon: float = 1.5,
                 wall_horizon: float = 0.3, margin: float = 0.02, neighbour_distance: float = 2.0,
                 clearance: float = 0.05) -> None:
        self.env = env
        self.speed, self.slow_time = speed, slow_time
        self.time_horizon, self.wall_horizon = time_horizon, wall_horizon
        self.margin, self.neighbour_distance = margin, neighbour_distance
        self.clearance = clearance
        self._sim: pyrvo.RVOSimulator | None = None
        self._walls_of: object = None
        self._space: FreeSpace | None = None
        self._fields: DistanceFields | None = None
        self._own: np.ndarray = np.zeros(0, bool)  # per target: its path follows the planner's field
        self._lead = np.zeros(0, dtype=np.intp)  # per goal: the target whose field leads there
        self._goal_points = np.zeros((0, 2))  # per goal: where its robot stops (a target, or a pair's midpoint)
        self.target = np.zeros(0, dtype=np.intp)

    def reset(self) -> None:
        """Per map: the ORCA simulator holding its walls, and the wider free space; per episode: the
        planner's fields of the targets and the goals (targets, pairs of targets)."""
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
            try:
                self._space = FreeSpace(world.occupancy, env.robot_radius + self.clearance)
            except MapError:  # no room for the larger robot anywhere: the world's fields only
                self._space = None
        targets = env.snapshot().target_positions
        self._own = np.zeros(len(targets), bool) if self._space is None else self._space.reaches(targets)
        self._fields = self._space.fields(targets[self._own]) if self._own.any() else None
        self._lead, self._goal_points = self._goals(targets, 2.0 * env.success_distance - 0.02)

    @staticmethod
    def _goals(targets: np.ndarray, pair_distance: float) -> tuple[np.ndarray, np.ndarray]:
        """Targets paired greedily, nearest pairs first, when closer than ``pair_distance``: one goal per pair
        (its midpoint, led to by the first target's field) and one per single target."""
        apart = np.linalg.norm(targets[:, None, :] - targets[None, :, :], axis=-1)
        paired = np.zeros(len(targets), bool)
        lead, points = [], []
        for flat in np.argsort(apart, axis=None, kind="stable").tolist():
            a, b = divmod(flat, len(targets))
            if a < b and apart[a, b] < pair_distance and not paired[a] and not paired[b]:
                paired[[a, b]] = True
                lead.append(a)
                points.append(0.5 * (targets[a] + targets[b]))
        for k in np.flatnonzero(~paired).tolist():
            lead.append(k)
            points.append(targets[k])
        return np.array(lead, dtype=np.intp), np.array(points).reshape(-1, 2)

    def preferred_velocities(self) -> np.ndarray:
        """[N, 2]: each robot's velocity down its goal's field (zero without a goal); within twice the
        success distance of it, straight at the goal's point (a target, or a pair's midpoint)."""
        distances, descent = self.env.robot_distances
        positions = self.env.snapshot().robot_positions
        if self._fields is not None:  # robots outside the planner's free space (a narrow passage) keep the world's
            inside = np.flatnonzero(self._space.reaches(positions))
            descent = descent.copy()
            descent[np.ix_(inside, np.flatnonzero(self._own))] = self._fields.read(positions[inside])[1]
        goal = assign(distances[:, self._lead])
        self.target = np.where(goal >= 0, self._lead[goal], -1)
        preferred = np.zeros((self.env.num_robots, 2))
        has = np.flatnonzero(goal >= 0)
        k = self.target[has]
        speed = np.minimum(self.speed, distances[has, k] / self.slow_time)
        preferred[has] = descent[has, k] * speed[:, None]
        to_point = self._goal_points[goal[has]] - positions[has]
        gap = np.hypot(to_point[:, 0], to_point[:, 1])
        close = (distances[has, k] < 2.0 * self.env.success_distance) & (gap > 0.0)
        step = np.minimum(self.speed, gap / self.slow_time) / np.maximum(gap, 1e-12)
        preferred[has[close]] = to_point[close] * step[close, None]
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
        own = np.cumsum(self._own) - 1  # a target's column among the planner's own fields
        out = []
        for i, k in enumerate(self.target.tolist()):
            if k < 0:
                out.append(np.zeros((0, 2)))
                continue
            path_fields, column = (self._fields, own[k]) if self._own[k] else (fields, k)
            point, line = snap.robot_positions[i].copy(), [snap.robot_positions[i].copy()]
            for _ in range(limit):
                distance, descent = path_fields.read(point[None, :])
                if distance[0, column] <= step:
                    break
                point = point + step * descent[0, column]
                line.append(point.copy())
            line.append(fields.targets[k].copy())
            out.append(np.array(line))
        return out
