"""O: N robots cover M targets among walls, sensing them with a laser scan (beyond the paper; issue 39).

B's robots and dynamics (radius 0.15 m, the force action, either drive) in a world whose static
obstacles come from a map in map_server's format (``map``: a YAML path) or, without one, from a random
map drawn for each episode from its seed (a walled 6 m x 6 m room with partition walls with doors, a
corridor and boxes: :func:`tdec_sim.core.maps.random_map`). The map's wall cells (everything not free,
and all outside the map) become pymunk static boxes, merged into as few axis-aligned rectangles as the
grid allows, so physics, scan and distance fields agree to the cell.

Rewards keep the paper's decomposition, eq. (38): one sub-task per target, ``r_k^i = -min_j d(T_k, A_j)
+ rho^i``, where ``rho^i = collision_penalty`` (-1) on a step in which robot i begins a contact with
another robot or with a wall (the onset rule, as B: one penalty per contact). A wall contact begins on a
step in which the robot touches a wall after a whole step of touching none, so sliding from one wall box
onto the next, or the contact solver's flicker at a corner, is not a new contact. d is the distance
along free space: each target's fast-marching field over the grid with walls inflated by the robot
radius (:class:`tdec_sim.core.maps.DistanceFields`), read at the robot's position. A straight-line
distance would reward a robot for pressing against a wall that stands between it and its target;
along free space, going round the wall is what pays.
Success, as B: every target has a robot centre within ``success_distance`` of it (along free space).

The observation has one size for every N and M (:func:`obstacle_observations`, the layout in
:meth:`ObstacleEnv.observation_layout`); every vector in it is in the map's frame, on both drives.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pymunk

from tdec_sim.core.maps import DistanceFields, FreeSpace, MapError, OccupancyMap, RandomMapSpec, load_map, random_map
from tdec_sim.core.scan import Scanner, ScanResult, resample_scan
from tdec_sim.core.scenarios.base import TASK_NAMES_KEY, StepResult, WorldSnapshot
from tdec_sim.core.scenarios.navigation import ROBOT_COLLISION_TYPE, NavigationEnv, add_discs, option_array

WALL_COLLISION_TYPE = 3
# One record per observed target, then per observed peer (see obstacle_observations).
TARGET_FIELDS = ("dx", "dy", "distance", "descent_x", "descent_y", "other_distance", "present")
PEER_FIELDS = ("dx", "dy", "dvx", "dvy", "present")
_MAP_TRIES = 20  # random maps drawn per episode before the settings are declared impossible
_BORDER = 1.0  # m: thickness of the static boxes round the map (outside the map is wall)


def obstacle_observations(
    fields: DistanceFields,
    robot_positions: np.ndarray,
    robot_velocities: np.ndarray,
    robot_headings: np.ndarray,
    scans: np.ndarray,
    nearest_targets: int,
    nearest_peers: int,
    reading: tuple[np.ndarray, np.ndarray] | None = None,
    every_target: bool = False,
) -> np.ndarray:
    """Every robot's observation [N, D] float32 in ``ObstacleEnv``'s layout, from map-frame state.

    Row i: the scan (K ranges in metres, beam k pointing at map angle -pi + 2 pi k / K); own velocity
    (2) and heading as (cos, sin) (2); then the ``nearest_targets`` targets nearest along free space,
    nearest first, each as ``TARGET_FIELDS``: T_k - A_i (2), the free-space distance d_k(A_i) (1),
    the unit direction in which d_k falls fastest at A_i (2: the way round the walls), the
    free-space distance of the nearest other robot to T_k (1; with no other robot, the field's largest
    value) and 1 (present); then the ``nearest_peers`` nearest other robots (straight line), each as
    ``PEER_FIELDS``: A_j - A_i (2), v_j - v_i (2) and 1. Records beyond the targets or peers there are
    stay zero, mask included. The world and a deploy node (the map from /map, odometry, a LaserScan
    through ``tdec_sim.core.scan.resample_scan``) both build observations here, so a deployed policy
    sees what it trained on. ``reading`` may pass ``fields.read(robot_positions)`` when it is at hand.
    ``every_target`` appends every target's record in the world's order (M records of ``TARGET_FIELDS``):
    the ``target_records`` block of ``critic_records``, for a learner's values, never a policy's input.
    """
    p = np.asarray(robot_positions, np.float64)
    v = np.asarray(robot_velocities, np.float64)
    n, k = len(p), scans.shape[1]
    distances, descent = fields.read(p) if reading is None else reading
    m = distances.shape[1]
    t_size, p_size = len(TARGET_FIELDS), len(PEER_FIELDS)
    size = k + 4 + t_size * nearest_targets + p_size * nearest_peers
    obs = np.zeros((n, size + (t_size * m if every_target else 0)), dtype=np.float32)
    obs[:, :k] = scans
    obs[:, k : k + 2] = v
    obs[:, k + 2 : k + 4] = np.exp(1j * np.asarray(robot_headings))[:, None].view(np.float64)
    rows = np.arange(n)[:, None]
    shown = min(nearest_targets, m)
    every = np.empty((n, m, t_size))  # every target's record for every robot, then the nearest picked
    np.subtract(fields.targets, p[:, None, :], out=every[:, :, 0:2])  # in place: one numpy call fewer
    every[:, :, 2] = distances
    every[:, :, 3:5] = descent
    if n > 1:  # the nearest other robot: the nearest robot, or for the nearest robot itself the second
        two = distances.copy()
        two.partition(1, axis=0)  # the method: np.partition's wrapper costs as much again on these small arrays
        every[:, :, 5] = two[0]
        every[distances.argmin(axis=0), np.arange(m), 5] = two[1]
    else:
        every[:, :, 5] = fields.longest
    every[:, :, 6] = 1.0
    order = distances.argsort(axis=1, kind="stable")[:, :shown]
    start = k + 4
    obs[:, start : start + t_size * shown] = every[rows, order].reshape(n, -1)
    if every_target:
        obs[:, size:] = every.reshape(n, m * t_size)
    start += t_size * nearest_targets
    shown = min(nearest_peers, n - 1)
    if shown > 0:
        every = np.empty((n, n, p_size))
        np.subtract(p, p[:, None, :], out=every[:, :, 0:2])  # [i, j]: A_j - A_i
        np.subtract(v, v[:, None, :], out=every[:, :, 2:4])
        every[:, :, 4] = 1.0
        square = np.einsum("ijd,ijd->ij", every[:, :, 0:2], every[:, :, 0:2]) + _diagonal(n)
        order = square.argsort(axis=1, kind="stable")[:, :shown]
        obs[:, start : start + p_size * shown] = every[rows, order].reshape(n, -1)
    return obs


class MapObserver:
    """ObstacleEnv's observation for one robot of a real stack: from the map (``/map``), every robot's pose
    and velocity (odometry), the targets, and this robot's own laser scan (any ``LaserScan``).

    The deploy node's half of :func:`obstacle_observations`: the map's free space is made once per map,
    the targets' free-space distance fields once per target set (they are static within an episode),
    and the robot's scan is turned into the map-aligned beams of the trained world
    (:func:`tdec_sim.core.scan.resample_scan`). Another robot's scan never enters robot ``i``'s row.
    """

    def __init__(self, robot_radius: float, num_beams: int, scan_range: float, nearest_targets: int,
                 nearest_peers: int) -> None:
        self.robot_radius, self.num_beams, self.scan_range = robot_radius, num_beams, scan_range
        self.nearest_targets, self.nearest_peers = nearest_targets, nearest_peers
        self.occupancy: OccupancyMap | None = None
        self._free: FreeSpace | None = None
        self._fields: DistanceFields | None = None
        self._targets: np.ndarray | None = None

    def set_map(self, occupancy: OccupancyMap) -> None:
        """Use ``occupancy`` from now on (a :class:`MapError` when no robot fits on it: the old map stays)."""
        free = FreeSpace(occupancy, self.robot_radius, "the received map")
        self.occupancy, self._free, self._fields, self._targets = occupancy, free, None, None

    def observe(self, robot: int, positions: np.ndarray, velocities: np.ndarray, headings: np.ndarray,
                targets: np.ndarray, ranges: np.ndarray, angle_min: float, angle_increment: float,
                range_min: float, range_max: float) -> np.ndarray:
        """Robot ``robot``'s (0-based) observation [D] float32; :class:`MapError` for targets robots cannot reach."""
        if self._free is None:
            raise MapError("no map yet: the observation needs the map the robots move on")
        targets = np.asarray(targets, np.float64).reshape(-1, 2)
        if self._targets is None or self._targets.shape != targets.shape or (self._targets != targets).any():
            self._fields, self._targets = self._free.fields(targets), targets.copy()
        headings = np.asarray(headings, np.float64)
        scans = np.zeros((len(positions), self.num_beams))
        scans[robot] = resample_scan(ranges, angle_min, angle_increment, range_min, range_max, float(headings[robot]),
                                     self.num_beams, self.scan_range)
        return obstacle_observations(self._fields, positions, velocities, headings, scans, self.nearest_targets,
                                     self.nearest_peers)[robot]


@functools.cache
def _diagonal(n: int) -> np.ndarray:
    """[n, n]: +inf on the diagonal (a robot is not its own peer), 0 elsewhere."""
    return np.where(np.eye(n, dtype=bool), np.inf, 0.0)


@dataclasses.dataclass(frozen=True)
class World:
    """One map made ready for a world: where robots fit, its scanner and its walls as boxes (metres)."""

    occupancy: OccupancyMap
    free_space: FreeSpace
    scanner: Scanner
    rectangles: np.ndarray  # [R, 4] x_min, y_min, x_max, y_max


def build_world(occupancy: OccupancyMap, robot_radius: float, num_beams: int, scan_range: float,
                name: str = "the map") -> World:
    """Everything a world derives from a map, once per map; :class:`MapError` when no robot fits on it."""
    return World(occupancy, FreeSpace(occupancy, robot_radius, name), Scanner(occupancy, num_beams, scan_range),
                 occupancy.wall_rectangles())


def _half_extent(occupancy: OccupancyMap) -> float:
    """The half side of the origin-centred square that holds the whole map (WorldSnapshot's convention)."""
    return max(abs(b) for b in occupancy.bounds)


class ObstacleEnv(NavigationEnv):
    """O: N robots (default 4) and M = N targets among walls, each robot sensing a K-beam scan.

    Observation of robot i (float32; ``observation_layout`` names the blocks, ``obstacle_observations``
    builds them): ``scan`` (K), ``own_velocity`` (2), ``own_heading`` (cos, sin; (1, 0) on holonomic
    robots, which never turn), ``nearest_targets`` (7 per target, ``TARGET_FIELDS``), ``nearest_peers``
    (5 per peer, ``PEER_FIELDS``). All vectors are in the map's frame on both drives, the frame of
    the force action: a policy turns "the free way is north-east" into a push north-east without
    knowing its heading, one layout serves both drives (a holonomic policy drives unicycles, as on
    B), and a deploy node gets the map-aligned scan from the robot's LaserScan and its heading.

    ``map``: a map_server YAML (loaded once; a bad one is a :class:`MapError`) or None for a random
    map per episode (``map_size`` metres square, 0.05 m cells, drawn from the episode's seed).
    ``num_beams`` beams over 360 degrees up to ``scan_range`` metres (a TurtleBot 3's LDS reaches
    3.5 m). ``nearest_targets`` / ``nearest_peers``: how many records the observation holds.
    ``critic_records``: the observation ends with every target's record in the world's order
    (``target_records``, 7 M values), for centralised training: a learner's per-target values read it
    (target k's record beside sub-task k's reward), its policy does not (issue 40's eppo_tdec, as
    ``train_env_kwargs``; its evaluations and deployment observe without it).
    Everything else (``drive``, ``collision_penalty``, ``success_distance``, the dynamics) is B's.

    Reset options: ``robot_positions`` [N, 2] and ``target_positions`` [M, 2] (metres, each where a
    robot centre fits and reachable from the others, else :class:`MapError`), ``robot_headings`` [N].
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "tdec_obstacles", "render_modes": []}

    def __init__(
        self,
        num_agents: int = 4,
        num_targets: int | None = None,
        map: str | None = None,  # shadows the builtin: it is the and map_server's name
        map_size: float = 6.0,
        num_beams: int = 32,
        scan_range: float = 3.5,
        nearest_targets: int = 4,
        nearest_peers: int = 4,
        max_steps: int = 200,
        critic_records: bool = False,
        **navigation_params: Any,
    ) -> None:
        if "half_extent" in navigation_params:
            raise ValueError("obstacles takes its extent from the map: pass map (a YAML) or map_size, not half_extent")
        if num_beams < 1 or nearest_targets < 1 or nearest_peers < 0:
            raise ValueError("num_beams and nearest_targets must be positive and nearest_peers non-negative, got "
                             f"{num_beams}, {nearest_targets}, {nearest_peers}")
        if not (math.isfinite(scan_range) and scan_range > 0.0 and math.isfinite(map_size) and map_size > 0.0):
            raise ValueError(f"scan_range and map_size must be positive metres, got {scan_range}, {map_size}")
        self.num_beams, self.scan_range = num_beams, scan_range
        self.nearest_targets, self.nearest_peers = nearest_targets, nearest_peers
        self.critic_records = bool(critic_records)
        self._num_targets_of_layout = num_targets if num_targets is not None else num_agents
        self.random_map_spec = RandomMapSpec(size=map_size)
        occupancy = None if map is None else load_map(map)
        half = map_size / 2.0 if occupancy is None else _half_extent(occupancy)
        super().__init__(num_agents=num_agents, num_targets=num_targets, max_steps=max_steps, half_extent=half,
                         **navigation_params)
        self.map_path = map
        self._wall_contacts = np.zeros(self.num_robots, dtype=np.int64)  # wall boxes each robot touches now
        self._wall_touched = np.zeros(self.num_robots, dtype=bool)  # touched a wall during this step
        self._wall_touched_before = np.zeros(self.num_robots, dtype=bool)  # ... during the step before
        self._fixed = None if occupancy is None else self._checked_world(occupancy, str(map))
        self._next_fixed = self._fixed
        self._world = self._fixed
        self._fields: DistanceFields | None = None
        self._reading: tuple[np.ndarray, np.ndarray] | None = None  # the fields read at the robots, this step
        if self._fixed is None:  # fail now, not in the first episode, if random maps cannot hold the team
            self._random_world(np.random.default_rng(0))

    def _checked_world(self, occupancy: OccupancyMap, name: str) -> World:
        """A file map made ready, with one trial placement so that a map too small fails at once."""
        world = build_world(occupancy, self.robot_radius, self.num_beams, self.scan_range, name)
        self._place(world, np.random.default_rng(0), {})
        return world

    def change_map(self, path: str | None) -> None:
        """Use the map at ``path`` (None: random maps) from the next reset on; a bad map raises
        :class:`MapError` and changes nothing, so a node keeps serving the map it has."""
        if path is None:
            self._random_world(np.random.default_rng(0))
            self._next_fixed = None
        else:
            self._next_fixed = self._checked_world(load_map(path), str(path))
        self.map_path = path

    def observation_layout(self) -> list[tuple[str, int]]:
        return [
            ("scan", self.num_beams),
            ("own_velocity", 2),
            ("own_heading", 2),
            ("nearest_targets", len(TARGET_FIELDS) * self.nearest_targets),
            ("nearest_peers", len(PEER_FIELDS) * self.nearest_peers),
        ] + ([("target_records", len(TARGET_FIELDS) * self._num_targets_of_layout)] if self.critic_records else [])

    def _random_world(self, rng: np.random.Generator) -> tuple[World, np.ndarray, np.ndarray]:
        """A random map from ``rng`` that holds the team, with the team placed on it (redrawn until one does)."""
        for _ in range(_MAP_TRIES):
            occupancy = random_map(rng, self.random_map_spec)
            try:
                world = build_world(occupancy, self.robot_radius, self.num_beams, self.scan_range, "a random map")
                return (world, *self._place(world, rng, {}))
            except MapError:
                continue
        raise MapError(f"{_MAP_TRIES} random {self.random_map_spec.size:g} m maps in a row could not hold "
                       f"{self.num_robots} robots and {self.num_targets} targets; use fewer or a larger map_size")

    def _place(self, world: World, rng: np.random.Generator, options: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Robots, then targets: from the reset options (checked) or drawn in the free space robots share."""
        placed = []
        for key, count, separation, what in (("robot_positions", self.num_robots, 2.0 * self.robot_radius, "robots"),
                                              ("target_positions", self.num_targets, 0.0, "targets")):
            given = option_array(options, key, count, math.inf)
            if given is None:
                placed.append(world.free_space.place(rng, count, separation, what))
                continue
            bad = np.flatnonzero(~world.free_space.reaches(given))
            if len(bad):
                x, y = given[bad[0]]
                raise MapError(f"{what[:-1]} {bad[0] + 1} at ({x:.2f}, {y:.2f}) cannot be reached by the robots on "
                               f"{world.free_space.name} (it is not in the free space they share, walls inflated by "
                               f"the robot radius); move it into that free space")
            placed.append(given)
        return placed[0], placed[1]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """A new map (random maps: drawn from the seed first) and placement; the pymunk world is rebuilt."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        self._fixed = self._next_fixed
        if self._fixed is None:
            if "robot_positions" in options or "target_positions" in options:
                world, *_ = self._random_world(self._rng)
                robots, targets = self._place(world, self._rng, options)
            else:
                world, robots, targets = self._random_world(self._rng)
        else:
            world = self._fixed
            robots, targets = self._place(world, self._rng, options)
        self._world = world
        self._space = self._walled_space(world)
        shapes = add_discs(self._space, robots, None, self.robot_radius, self.robot_mass,
                           self.robot_elasticity if self.drive == "holonomic" else 0.0, ROBOT_COLLISION_TYPE)
        self._shape_index = {shape: i for i, shape in enumerate(shapes)}
        onset = self.collision_rule == "onset"
        event = "begin" if onset else "pre_solve"
        self._space.on_collision(ROBOT_COLLISION_TYPE, ROBOT_COLLISION_TYPE, **{event: self._on_robot_contact})
        if onset:
            self._space.on_collision(ROBOT_COLLISION_TYPE, WALL_COLLISION_TYPE, begin=self._on_wall_begin,
                                     separate=self._on_wall_separate)
        else:
            self._space.on_collision(ROBOT_COLLISION_TYPE, WALL_COLLISION_TYPE, pre_solve=self._on_wall_touch)
        self._robots.bind(self._space, [s.body for s in shapes])
        self._target_pos = targets
        self._target_vel = np.zeros((self.num_targets, 2))
        self._fields = world.free_space.fields(targets)
        self._reset_headings(options)
        self._steps = 0
        self._touched.fill(False)
        self._wall_contacts.fill(0)
        self._wall_touched.fill(False)
        self._wall_touched_before.fill(False)
        self.agents = list(self.possible_agents)
        self._robot_pos, self._robot_vel = self._robots.state()
        obs, _ = self._observe_all()
        return (
            dict(zip(self.possible_agents, obs, strict=True)),
            {a: {TASK_NAMES_KEY: self.task_names} for a in self.possible_agents},
        )

    def _walled_space(self, world: World) -> pymunk.Space:
        """A pymunk space holding the map's wall boxes and a frame of boxes round the map."""
        space = pymunk.Space()
        space.damping = self._damping_per_second
        space.collision_slop = 0.01 * self.robot_radius
        x0, y0, x1, y1 = world.occupancy.bounds
        b = _BORDER
        frame = np.array([[x0 - b, y0 - b, x1 + b, y0], [x0 - b, y1, x1 + b, y1 + b],
                          [x0 - b, y0, x0, y1], [x1, y0, x1 + b, y1]])
        for left, bottom, right, top in np.concatenate([world.rectangles, frame]).tolist():
            box = pymunk.Poly(space.static_body, [(left, bottom), (right, bottom), (right, top), (left, top)])
            box.elasticity = 1.0
            box.friction = 0.0
            box.collision_type = WALL_COLLISION_TYPE
            space.add(box)
        return space

    def _robot_of(self, arbiter: pymunk.Arbiter) -> int:
        a, b = arbiter.shapes
        return self._shape_index[a] if a in self._shape_index else self._shape_index[b]

    def _on_wall_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        """The robot touches one more wall box (``begin`` fires once per box and contact)."""
        if space is not self._space:
            return
        i = self._robot_of(arbiter)
        self._wall_touched[i] = True
        self._wall_contacts[i] += 1

    def _on_wall_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        if space is not self._space:
            return
        i = self._robot_of(arbiter)
        self._wall_contacts[i] = max(0, self._wall_contacts[i] - 1)

    def _on_wall_touch(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        """``collision_rule="every_step"``: a robot touching a wall at any substep pays on that step."""
        self._wall_touched[self._robot_of(arbiter)] = True

    def step(self, actions: dict[str, np.ndarray]) -> StepResult:
        np.greater(self._wall_contacts, 0, out=self._wall_touched)  # a robot still against a wall touches it
        self._apply_actions(actions)
        walls = self._wall_touched  # only read below (contacts is a new array)
        if self.collision_rule == "onset":
            walls = walls & ~self._wall_touched_before
            self._wall_touched_before[:] = self._wall_touched
        obs, distances = self._observe_all()
        # ufunc reductions, not the methods: their Python wrappers cost more than the work at N <= 8
        min_distances = np.minimum.reduce(distances, axis=0)
        contacts = np.add.reduce(self._touched, axis=1) + walls
        vectors = self._reward_vectors(min_distances, contacts)
        success = bool(np.maximum.reduce(min_distances) <= self.success_distance)
        return self._pack(obs, vectors, contacts, success, False, self._steps >= self.max_steps)

    def _observe_all(self) -> tuple[np.ndarray, np.ndarray]:
        """Every robot's observation [N, D] and its free-space distance to every target [N, M]."""
        reading = self._reading = self._fields.read(self._robot_pos)
        scans = self._world.scanner.ranges(self._robot_pos, self.robot_radius)
        obs = obstacle_observations(self._fields, self._robot_pos, self._robot_vel, self._heading, scans,
                                    self.nearest_targets, self.nearest_peers, reading, self.critic_records)
        return obs, reading[0]

    def laser_scans(self) -> ScanResult:
        """Each robot's scan in its own frame (beams turn with the heading): ``robot<N>/scan``'s ranges."""
        self._require_world()
        return self._world.scanner.scan(self._robot_pos, self.robot_radius, self._heading)

    @property
    def world(self) -> World:
        """The current episode's map, free space, scanner and wall boxes."""
        self._require_world()
        return self._world

    @property
    def distance_fields(self) -> DistanceFields:
        """The current episode's free-space distance fields, one per target."""
        self._require_world()
        return self._fields

    @property
    def robot_distances(self) -> tuple[np.ndarray, np.ndarray]:
        """``distance_fields.read`` at the robots as they are now: distances [N, M] and descent directions
        [N, M, 2], as the last observation and reward used them (read-only; a planner needs no read of its own)."""
        self._require_world()
        return self._reading

    def _require_world(self) -> None:
        if self._fields is None:
            raise RuntimeError("no world yet: call reset() first")

    def snapshot(self) -> WorldSnapshot:
        self._require_world()
        occupancy = self._world.occupancy
        return dataclasses.replace(super().snapshot(), occupancy=occupancy, half_extent=_half_extent(occupancy))


def shipped_map(name: str) -> Path:
    """The YAML of a map that tdec_sim ships (``warehouse``, ``rooms``), from the source tree or the install."""
    here = Path(__file__).resolve().parents[3] / "maps" / f"{name}.yaml"
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("tdec_sim")) / "maps" / f"{name}.yaml"
    except (ImportError, LookupError):
        return here
