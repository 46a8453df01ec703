"""Simulation B of the paper: N holonomic robots cooperatively covering M static targets.

The world mimics MPE's ``simple_spread`` (the paper's environment [6]) in SI units on pymunk:
circular robots of radius 0.15 m and mass 1 kg, a force of ``force_gain * action`` N (MPE's
sensitivity 5), velocity damping of 25 % per 0.1 s step, M = N targets spawned uniformly. Unlike
MPE the room has walls (static pymunk segments at x, y = +-half_extent) and robot contacts are
resolved by pymunk's rigid-body solver instead of MPE's soft penalty force.

Rewards, eqs. (37)-(38): robot i's sub-reward for target k is
``r_k^i = -min_j dis(T_k, A_j) + rho^i`` with ``rho^i = collision_penalty`` (-1) on a step in which
robot i collides with another robot, else 0. The holistic reward is the sum over k, so it contains
M * rho^i. The paper says only that a colliding agent "will be flicked away with -1 penalty"; we
read that as an elastic bounce (``robot_elasticity`` 1) and one penalty per collision, charged on
the step the contact begins (``collision_rule="onset"``, pymunk's ``begin`` event). The older rule,
a penalty on every step two robots touch at any substep (``collision_rule="every_step"``), also
charges robots resting against each other on every step; measured in docs/experiments/
sim_b_plateau.md, it is what held MADPG(-TDec) at about -200 on B.

``cover_bonus`` (default 0: the paper's reward) adds that much to sub-task k on every step target k has
a robot within ``success_distance``: a training-time shaping for the last centimetres, which eq. (37)
prices at 1 per metre while success needs them.
"""

from __future__ import annotations

import functools
import math
from typing import Any, ClassVar

import numpy as np
import pymunk
import pymunk.batch as pmb
from gymnasium import spaces

from tdec_sim.core.dynamics import DRIVES, HolonomicDynamics, UnicycleLimits, libm, unicycle_command, wrap_angle
from tdec_sim.core.scenarios.base import (
    TASK_NAMES_KEY,
    StepResult,
    TaskDecomposedEnv,
    WorldSnapshot,
    agent_name,
)

ROBOT_COLLISION_TYPE = 1
COLLISION_RULES = ("onset", "every_step")  # see the module docstring
# Speeds below this are flushed to zero: with damping and no force a velocity decays
# geometrically into denormal floats (and sticks at 5e-324), making each pymunk step ~1.7x slower.
IDLE_SPEED = 1e-9
_SPAWN_TRIES = 2_000  # per disc; a room this full is a configuration error


def room_space(half_extent: float, damping_per_second: float, slop: float) -> pymunk.Space:
    """A pymunk space enclosed by four thick, frictionless, perfectly elastic static walls.

    Each wall is a segment of radius ``half_extent`` whose inner face lies on x, y = +-half_extent,
    so nothing can tunnel through it in one substep. ``collision_slop`` must be set in metres:
    pymunk's default of 0.1 assumes pixels and lets robots of radius 0.15 sink visibly into
    each other, bleeding energy.
    """
    space = pymunk.Space()
    space.damping = damping_per_second
    space.collision_slop = slop
    thickness = half_extent
    c = half_extent + thickness
    corners = [(-c, -c), (c, -c), (c, c), (-c, c)]
    for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
        wall = pymunk.Segment(space.static_body, a, b, thickness)
        wall.elasticity = 1.0
        wall.friction = 0.0
        space.add(wall)
    return space


def add_discs(
    space: pymunk.Space,
    positions: np.ndarray,
    velocities: np.ndarray | None,
    radius: float,
    mass: float,
    elasticity: float,
    collision_type: int,
) -> list[pymunk.Shape]:
    """Add one non-rotating frictionless disc body per row of ``positions``; returns their shapes."""
    shapes = []
    for k, p in enumerate(positions.tolist()):
        body = pymunk.Body(mass, math.inf)
        body.position = (p[0], p[1])
        if velocities is not None:
            body.velocity = (float(velocities[k, 0]), float(velocities[k, 1]))
        shape = pymunk.Circle(body, radius)
        shape.elasticity = elasticity
        shape.friction = 0.0
        shape.collision_type = collision_type
        space.add(body, shape)
        shapes.append(shape)
    return shapes


class BodyBatch:
    """Reads and writes the dynamic bodies of a space with a single native call each (pymunk.batch).

    Per-body attribute access costs about a microsecond per call from Python; with 32 robots
    that alone would dominate a step. One BodyBatch lives as long as its env and is re-bound to
    each episode's new space: pymunk 7.4 never frees a ``batch.Buffer``'s native arrays, so
    creating buffers per episode would leak. The batch iterator also visits the static body,
    so record rows are mapped to our body order at every ``bind``.
    """

    _FIELDS = pmb.BodyFields.POSITION | pmb.BodyFields.VELOCITY

    def __init__(self) -> None:
        layout = pmb.get_body_layout(self._FIELDS)
        self._stride = layout.float_stride
        pos, vel = layout[pmb.BodyFields.POSITION][0], layout[pmb.BodyFields.VELOCITY][0]
        self._pos, self._vel = slice(pos, pos + 2), slice(vel, vel + 2)
        self._read = pmb.Buffer()
        self._force_buf = pmb.Buffer()
        self._velocity_buf = pmb.Buffer()
        self._count = -1
        self._rows = np.zeros(0, dtype=np.intp)

    def bind(self, space: pymunk.Space, bodies: list[pymunk.Body]) -> None:
        """Serve ``bodies``, all dynamic bodies of ``space`` in our order; forces start at zero."""
        self._space = space
        self._read.clear()
        pmb.get_space_bodies(space, pmb.BodyFields.BODY_ID, self._read)
        ids = np.frombuffer(self._read.int_buf(), dtype=np.uintp).tolist()
        self._rows = np.array([ids.index(b.id) for b in bodies], dtype=np.intp)
        if len(ids) - len(bodies) != ids.count(space.static_body.id):
            raise ValueError("a BodyBatch must serve every dynamic body of its space")
        if len(ids) != self._count:
            self._count = len(ids)
            self._forces = np.zeros((self._count, 2))
            self._force_buf.set_float_buf(self._forces)
            self._velocities = np.zeros((self._count, 2))
            self._velocity_buf.set_float_buf(self._velocities)
        self._forces.fill(0.0)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh [K, 2] position and velocity arrays, in body order."""
        self._read.clear()
        pmb.get_space_bodies(self._space, self._FIELDS, self._read)
        records = np.frombuffer(self._read.float_buf()).reshape(self._count, self._stride)[self._rows]
        return records[:, self._pos], records[:, self._vel]

    def set_forces(self, forces: np.ndarray) -> None:
        """Remember the [K, 2] forces that ``apply_forces`` writes before each substep."""
        self._forces[self._rows] = forces

    def apply_forces(self) -> None:
        """Write the remembered forces; needed before every substep because pymunk zeroes forces."""
        pmb.set_space_bodies(self._space, pmb.BodyFields.FORCE, self._force_buf)

    def set_velocities(self, velocities: np.ndarray) -> None:
        """Overwrite the [K, 2] velocities (the static body's record stays zero)."""
        self._velocities[self._rows] = velocities
        pmb.set_space_bodies(self._space, pmb.BodyFields.VELOCITY, self._velocity_buf)


def sample_separated(rng: np.random.Generator, count: int, limit: float, min_distance: float) -> np.ndarray:
    """``count`` points uniform in [-limit, limit]^2, pairwise more than ``min_distance`` apart.

    Rejection sampling, one point at a time, so a seed always yields the same layout.
    """
    points = np.empty((count, 2))
    for k in range(count):
        for _ in range(_SPAWN_TRIES):
            p = rng.uniform(-limit, limit, 2)
            d = points[:k] - p
            if k == 0 or (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]).min() > min_distance * min_distance:
                points[k] = p
                break
        else:
            raise ValueError(
                f"cannot place {count} discs {min_distance} m apart in a {2 * limit:.2f} m square; enlarge half_extent"
            )
    return points


def option_array(options: dict[str, Any], key: str, rows: int, limit: float) -> np.ndarray | None:
    """A validated [rows, 2] float array from ``options[key]`` inside [-limit, limit]^2, or None."""
    if key not in options:
        return None
    value = np.array(options[key], dtype=np.float64)
    if value.shape != (rows, 2) or not np.isfinite(value).all():
        raise ValueError(f"reset option {key!r} must be a finite [{rows}, 2] array, got shape {value.shape}")
    if np.abs(value).max(initial=0.0) > limit:
        raise ValueError(f"reset option {key!r} must lie within +-{limit:.4f} m (inside the walls)")
    return value


@functools.cache
def _others(n: int) -> np.ndarray:
    """Row i: the indices of every robot but i, in increasing order."""
    return np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.intp).reshape(n, n - 1)


def navigation_observations(
    robot_positions: np.ndarray,
    robot_velocities: np.ndarray,
    target_positions: np.ndarray,
    target_velocities: np.ndarray | None = None,
    rel_targets: np.ndarray | None = None,
) -> np.ndarray:
    """Every robot's observation [N, D] float32 from world-frame state, in ``NavigationEnv``'s layout.

    Row i: own position A_i (2), own velocity (2), T_k - A_i for every target k (2 each), the
    targets' velocities if given (2 each, simulation C), then A_j - A_i for every other robot j
    in increasing id. Positions [N, 2] / [M, 2] and velocities in metres and m/s, one common frame.
    The world's scenarios and the deploy node (which reads the same state from Odometry and a
    PoseArray) both build observations here, so a deployed policy sees exactly what it trained on.
    ``rel_targets`` [N, M, 2] may pass T_k - A_i when the caller already has it.
    """
    p = np.asarray(robot_positions, np.float64)
    n, m = len(p), len(target_positions)
    if rel_targets is None:
        rel_targets = np.asarray(target_positions, np.float64)[None, :, :] - p[:, None, :]
    extra = 0 if target_velocities is None else 2 * m
    obs = np.empty((n, 4 + 2 * m + extra + 2 * (n - 1)), dtype=np.float32)
    obs[:, 0:2] = p
    obs[:, 2:4] = robot_velocities
    end = 4 + 2 * m
    obs[:, 4:end] = rel_targets.reshape(n, 2 * m)
    if target_velocities is not None:
        obs[:, end : end + extra] = np.asarray(target_velocities).reshape(1, 2 * m)
        end += extra
    obs[:, end:] = (p[_others(n)] - p[:, None, :]).reshape(n, 2 * (n - 1))
    return obs


class NavigationEnv(TaskDecomposedEnv):
    """Simulation B: cooperative navigation with the decomposed rewards of eqs. (37)-(38).

    Observation of robot i (float32), in this order (see ``observation_layout``):
    own position (2), own velocity (2), target positions relative to robot i (T_k - A_i,
    2 per target, k = 1..M), relative positions of the other robots (A_j - A_i, 2 each, j in
    increasing id, skipping i). Action: Box(-1, 1, (2,)) force direction x, y; values outside
    [-1, 1] are clipped, the applied force is ``force_gain * action``. Every step is ``dt``
    seconds made of ``substeps`` pymunk steps; episodes are truncated after ``max_steps``.
    Success: every target has some robot centre within ``success_distance`` (default: the
    robot radius, i.e. the target lies under a robot).

    ``drive``: ``"holonomic"`` (the paper's robots, pushed by the force above) or ``"differential"``:
    each robot a unicycle with a heading. The action keeps its meaning and its space, so one policy
    serves both drives: the force action gives the planar velocity the holonomic robot would reach
    in one step (``HolonomicDynamics.velocity_after``), and ``unicycle_command`` turns it into a
    forward speed v and a turn rate omega, limited by ``max_linear_speed`` (m/s) and
    ``max_angular_speed`` (rad/s), steered with ``heading_gain`` (/s). In every substep pymunk gets the
    force that brings the robot to v along its heading (a wheel controller holding its speed), then
    resolves contacts, which stop a unicycle without bouncing it (``robot_elasticity`` is ignored);
    the heading integrates omega. The observation keeps the holonomic layout: own velocity is the
    robot's planar velocity, the heading is not observed.

    Reset options (for tests and scripted starts; other keys are ignored, as Gymnasium allows):
    ``robot_positions`` [N, 2] and ``target_positions`` [M, 2] in metres, replacing the
    random spawn. Robots spawn without touching each other; targets spawn independently.
    Differential drive: ``robot_headings`` [N] in radians; by default uniform in [-pi, pi), drawn
    after the targets, so a seed gives both drives the same robots and targets.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "tdec_navigation", "render_modes": []}
    _target_velocities_observed = False

    def __init__(
        self,
        num_agents: int = 3,
        num_targets: int | None = None,
        max_steps: int = 50,
        half_extent: float = 1.0,
        robot_radius: float = 0.15,
        robot_mass: float = 1.0,
        damping: float = 0.25,
        max_speed: float | None = None,
        force_gain: float = 5.0,
        robot_elasticity: float = 1.0,
        target_radius: float = 0.05,
        success_distance: float | None = None,
        collision_penalty: float = -1.0,
        collision_rule: str = "onset",
        cover_bonus: float = 0.0,
        dt: float = 0.1,
        substeps: int = 4,
        drive: str = "holonomic",
        max_linear_speed: float = UnicycleLimits.max_linear_speed,
        max_angular_speed: float = UnicycleLimits.max_angular_speed,
        heading_gain: float = UnicycleLimits.heading_gain,
        render_mode: str | None = None,
    ) -> None:
        """``damping`` is MPE's: the fraction of velocity lost per ``dt`` when no force acts."""
        if num_agents < 1 or max_steps < 1 or substeps < 1:
            raise ValueError("num_agents, max_steps and substeps must be positive")
        if not 0.0 <= damping < 1.0:
            raise ValueError(f"damping must be in [0, 1), got {damping}")
        if min(half_extent, robot_radius, robot_mass, dt, target_radius) <= 0.0:
            raise ValueError("half_extent, robot_radius, robot_mass, dt and target_radius must be positive")
        if max_speed is not None and max_speed <= 0.0:
            raise ValueError(f"max_speed must be positive or None, got {max_speed}")
        if robot_radius >= half_extent:
            raise ValueError("the robots do not fit in the room")
        if collision_rule not in COLLISION_RULES:
            raise ValueError(f"collision_rule must be one of {COLLISION_RULES}, got {collision_rule!r}")
        if drive not in DRIVES:
            raise ValueError(f"drive must be one of {DRIVES}, got {drive!r}")
        if not math.isfinite(cover_bonus):
            raise ValueError(f"cover_bonus must be finite, got {cover_bonus}")
        self.cover_bonus = cover_bonus
        self.drive = drive
        self.unicycle_limits = UnicycleLimits(max_linear_speed, max_angular_speed, heading_gain)
        if render_mode is not None:
            raise ValueError("tdec worlds render through ROS markers or snapshot(); render_mode must be None")
        self.render_mode = render_mode
        self.num_robots = num_agents
        self.num_targets = num_agents if num_targets is None else num_targets
        if self.num_targets < 1:
            raise ValueError("num_targets must be positive")
        self.max_steps = max_steps
        self.half_extent = half_extent
        self.robot_radius = robot_radius
        self.robot_mass = robot_mass
        self.damping = damping
        self.max_speed = max_speed
        self._top_speed = math.inf if max_speed is None else max_speed
        self.force_gain = force_gain
        self.robot_elasticity = robot_elasticity
        self.target_radius = target_radius
        self.success_distance = robot_radius if success_distance is None else success_distance
        self.collision_penalty = collision_penalty
        self.collision_rule = collision_rule
        self.dt = dt
        self.substeps = substeps
        self._substep_dt = dt / substeps
        # pymunk's space.damping is the velocity fraction kept per second; MPE's is lost per dt.
        self._damping_per_second = (1.0 - damping) ** (1.0 / dt)

        self.possible_agents = [agent_name(i + 1) for i in range(num_agents)]
        self.agents = []
        self.task_names = tuple(f"target{k + 1}" for k in range(self.num_targets))
        self._obs_dim = sum(size for _, size in self.observation_layout())
        self._observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, (self._obs_dim,), np.float32) for a in self.possible_agents
        }
        self._action_spaces = {a: spaces.Box(-1.0, 1.0, (2,), np.float32) for a in self.possible_agents}
        n = num_agents
        self._touched = np.zeros((n, n), dtype=bool)
        self._rng = np.random.default_rng()
        self._steps = 0
        self._robot_pos = np.zeros((n, 2))
        self._robot_vel = np.zeros((n, 2))
        self._target_pos = np.zeros((self.num_targets, 2))
        self._target_vel = np.zeros((self.num_targets, 2))
        self._heading = np.zeros(n)  # differential drive: rad, and the last command (v, omega)
        self._linear = np.zeros(n)
        self._angular = np.zeros(n)
        self._held_commands: dict[int, tuple[float, float]] = {}
        self._space: pymunk.Space | None = None
        self._shape_index: dict[pymunk.Shape, int] = {}
        self._robots = BodyBatch()

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    def observation_layout(self) -> list[tuple[str, int]]:
        layout = [
            ("own_position", 2),
            ("own_velocity", 2),
            ("target_relative_positions", 2 * self.num_targets),
        ]
        if self._target_velocities_observed:
            layout.append(("target_velocities", 2 * self.num_targets))
        layout.append(("other_robot_relative_positions", 2 * (self.num_robots - 1)))
        return layout

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Rebuild the pymunk world from scratch so that a seed fixes the whole trajectory."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        limit = self.half_extent - self.robot_radius
        positions = option_array(options, "robot_positions", self.num_robots, limit)
        if positions is None:
            positions = sample_separated(self._rng, self.num_robots, limit, 2.0 * self.robot_radius)
        self._space = room_space(self.half_extent, self._damping_per_second, 0.01 * self.robot_radius)
        shapes = add_discs(
            self._space,
            positions,
            None,
            self.robot_radius,
            self.robot_mass,
            self.robot_elasticity if self.drive == "holonomic" else 0.0,
            ROBOT_COLLISION_TYPE,
        )
        self._shape_index = {shape: i for i, shape in enumerate(shapes)}
        event = "begin" if self.collision_rule == "onset" else "pre_solve"
        self._space.on_collision(ROBOT_COLLISION_TYPE, ROBOT_COLLISION_TYPE, **{event: self._on_robot_contact})
        self._robots.bind(self._space, [s.body for s in shapes])
        self._reset_targets(options)
        self._reset_headings(options)
        self._steps = 0
        self._touched.fill(False)
        self.agents = list(self.possible_agents)
        self._robot_pos, self._robot_vel = self._robots.state()
        rel_targets = self._target_pos[None, :, :] - self._robot_pos[:, None, :]
        obs = self._observe(rel_targets)
        return (
            dict(zip(self.possible_agents, obs, strict=True)),
            {a: {TASK_NAMES_KEY: self.task_names} for a in self.possible_agents},
        )

    def _reset_targets(self, options: dict[str, Any]) -> None:
        """Static targets are plain points: they take part in no physics."""
        limit = self.half_extent - self.target_radius
        positions = option_array(options, "target_positions", self.num_targets, limit)
        if positions is None:
            positions = self._rng.uniform(-limit, limit, (self.num_targets, 2))
        self._target_pos = positions
        self._target_vel = np.zeros((self.num_targets, 2))

    def _reset_headings(self, options: dict[str, Any]) -> None:
        """Differential drive: headings from the options or uniform, drawn last; robots start still."""
        n = self.num_robots
        self._linear, self._angular, self._held_commands = np.zeros(n), np.zeros(n), {}
        if self.drive != "differential":
            return
        if "robot_headings" in options:
            headings = np.array(options["robot_headings"], dtype=np.float64)
            if headings.shape != (n,) or not np.isfinite(headings).all():
                raise ValueError(f"reset option 'robot_headings' must be {n} finite angles, got shape {headings.shape}")
            self._heading = wrap_angle(headings)
        else:
            self._heading = self._rng.uniform(-math.pi, math.pi, n)

    def hold_unicycle_command(self, robot: int, linear: float, angular: float) -> None:
        """Differential drive: drive robot ``robot`` (0-based) at (v, omega) on the next step, ignoring its action.

        For a velocity command (cmd_vel's linear.x, angular.z) that bypasses the policy's law; clipped
        to the limits. A command holds for one step only.
        """
        if self.drive != "differential":
            raise RuntimeError("unicycle commands drive differential robots (drive='differential')")
        if not (math.isfinite(linear) and math.isfinite(angular)):
            raise ValueError(f"a unicycle command must be finite, got ({linear}, {angular})")
        lim = self.unicycle_limits
        self._held_commands[robot] = (float(np.clip(linear, -lim.max_linear_speed, lim.max_linear_speed)),
                                      float(np.clip(angular, -lim.max_angular_speed, lim.max_angular_speed)))

    def _on_robot_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        """Marks the pair: ``begin`` fires on the substep a contact starts, ``pre_solve`` on every overlapping one."""
        a, b = arbiter.shapes
        i, j = self._shape_index[a], self._shape_index[b]
        self._touched[i, j] = True
        self._touched[j, i] = True

    def _advance(self, h: float) -> None:
        """One physics substep of ``h`` seconds (subclasses add their own bodies)."""
        self._space.step(h)

    def step(self, actions: dict[str, np.ndarray]) -> StepResult:
        self._apply_actions(actions)
        rel_targets = self._target_pos[None, :, :] - self._robot_pos[:, None, :]
        obs = self._observe(rel_targets)
        min_distances = np.hypot(rel_targets[..., 0], rel_targets[..., 1]).min(axis=0)
        contacts = self._touched.sum(axis=1)
        vectors = self._reward_vectors(min_distances, contacts)
        success = bool((min_distances <= self.success_distance).all())
        return self._pack(obs, vectors, contacts, success, False, self._steps >= self.max_steps)

    def _apply_actions(self, actions: dict[str, np.ndarray]) -> None:
        """One world step of physics under every robot's action (clipped to [-1, 1]); contacts land in ``_touched``."""
        self._require_episode()
        act = np.array([actions[a] for a in self.possible_agents], dtype=np.float64)
        if act.shape != (self.num_robots, 2) or not np.isfinite(act).all():
            raise ValueError(f"expected a finite 2-vector action for each of {self.possible_agents}")
        np.minimum(np.maximum(act, -1.0, out=act), 1.0, out=act)  # np.clip, without its Python wrapper's cost
        self._touched.fill(False)
        if self.drive == "differential":
            self._drive_unicycles(act)
        else:
            self._push_discs(act)
        self._steps += 1

    def _push_discs(self, act: np.ndarray) -> None:
        """Holonomic robots: the force ``force_gain * act`` held over the step's substeps."""
        robots = self._robots
        robots.set_forces(act * self.force_gain)
        h = self._substep_dt
        for _ in range(self.substeps):
            robots.apply_forces()
            self._advance(h)
        self._robot_pos, self._robot_vel = robots.state()
        self._settle_robot_velocities()

    def _drive_unicycles(self, act: np.ndarray) -> None:
        """Differential robots: the law's (v, omega) (or a held command) tracked over the step's substeps.

        Before each substep every robot gets the force that brings its velocity to v along its
        heading by the end of the substep (an ideal wheel controller, no force limit); pymunk's
        contact solver then acts on that velocity, so robots stop against walls and each other
        instead of sinking in. The heading integrates omega.
        """
        desired = self.dynamics.velocity_after(self._robot_vel, act)
        linear, angular = unicycle_command(desired, self._heading, self.unicycle_limits)
        for robot, (v, omega) in self._held_commands.items():
            linear[robot], angular[robot] = v, omega
        self._held_commands = {}
        robots = self._robots
        heading = self._heading
        h = self._substep_dt
        keep = self.dynamics.keep ** (1.0 / self.substeps)  # pymunk's damping over one substep
        velocity = self._robot_vel
        for _ in range(self.substeps):
            heading = heading + angular * h
            target = linear[:, None] * np.stack([libm(math.cos, heading), libm(math.sin, heading)], axis=1)
            robots.set_forces(self.robot_mass * (target - keep * velocity) / h)
            robots.apply_forces()
            self._advance(h)
            _, velocity = robots.state()
        self._heading = wrap_angle(heading)
        self._linear, self._angular = linear, angular
        self._robot_pos, self._robot_vel = robots.state()
        self._settle_robot_velocities()

    def _reward_vectors(self, min_distances: np.ndarray, contacts: np.ndarray) -> np.ndarray:
        """Eq. (38) for every robot at once: [N, M] with r_k^i = -min_j dis(T_k, A_j) + rho^i."""
        rho = np.where(contacts > 0, self.collision_penalty, 0.0)
        vectors = rho[:, None] - min_distances[None, :]
        if self.cover_bonus:
            vectors += np.where(min_distances <= self.success_distance, self.cover_bonus, 0.0)[None, :]
        return vectors

    def _settle_robot_velocities(self) -> None:
        """Clamp to ``max_speed`` and flush idle speeds to zero, writing back only when needed."""
        v = self._robot_vel
        speed = np.hypot(v[:, 0], v[:, 1])
        if np.minimum.reduce(speed) >= IDLE_SPEED and np.maximum.reduce(speed) <= self._top_speed:
            return  # the usual case, in fewer numpy calls than the test below
        idle = (speed > 0.0) & (speed < IDLE_SPEED)
        if speed.max() <= self._top_speed and not idle.any():
            return
        factor = np.minimum(1.0, self._top_speed / np.maximum(speed, IDLE_SPEED))
        factor[idle] = 0.0
        self._robot_vel = v * factor[:, None]
        self._robots.set_velocities(self._robot_vel)

    def _observe(self, rel_targets: np.ndarray) -> np.ndarray:
        """All robots' observations as one fresh [N, D] float32 array (layout in the class docstring)."""
        return navigation_observations(self._robot_pos, self._robot_vel, self._target_pos,
                                       self._target_vel if self._target_velocities_observed else None,
                                       rel_targets=rel_targets)

    @property
    def dynamics(self) -> HolonomicDynamics:
        """The step dynamics of a free robot (no contact): what cmd_vel and the deploy node convert with."""
        return HolonomicDynamics(self.force_gain, self.robot_mass, self.damping, self.dt, self.substeps)

    def snapshot(self) -> WorldSnapshot:
        if self._space is None:
            raise RuntimeError("no world yet: call reset() first")
        return WorldSnapshot(
            robot_positions=self._robot_pos.copy(),
            robot_velocities=self._robot_vel.copy(),
            robot_headings=self._heading.copy(),
            robot_angular_velocities=self._angular.copy(),
            robot_radius=self.robot_radius,
            target_positions=self._target_pos.copy(),
            target_velocities=self._target_vel.copy(),
            target_radius=self.target_radius,
            half_extent=self.half_extent,
            time=self._steps * self.dt,
        )
