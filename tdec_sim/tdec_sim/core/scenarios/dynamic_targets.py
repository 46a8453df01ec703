"""Simulation C of the paper: navigation towards targets that bounce around the room.

Same robots, rewards (eqs. 37-38, implemented once in ``NavigationEnv``) and success rule as
simulation B; only the targets differ. Each target is a pymunk disc that moves at a constant
speed and bounces perfectly elastically (elasticity 1, no friction, no damping) off the walls
and off the other targets.

Design choices where the paper is silent:

* Targets live in their own pymunk space (with its own copy of the walls). Robots can therefore
  never push a target, and pymunk's space-wide damping, which the robots need, does not slow
  the targets. This is cheaper than per-body velocity callbacks and needs no collision filters.
* "A full elastic collision with a specific speed": after every substep each target's speed is
  restored to its initial value, keeping the direction the collision gave it. Wall bounces
  preserve speed anyway; the renormalisation only matters for target-target collisions (which
  exchange speed between equal masses) and for solver round-off.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from tdec_sim.core.dynamics import libm
from tdec_sim.core.scenarios.navigation import (
    BodyBatch,
    NavigationEnv,
    add_discs,
    option_array,
    room_space,
    sample_separated,
)

TARGET_COLLISION_TYPE = 2


class DynamicTargetsEnv(NavigationEnv):
    """Simulation C: N robots (default 4) and N targets moving at ``target_speed`` m/s.

    Observation of robot i (float32), in this order (see ``observation_layout``):
    own position (2), own velocity (2), target positions relative to robot i (2 per target),
    target velocities in the world frame (2 per target), relative positions of the other
    robots (2 each, increasing id, skipping i). Everything else is as in ``NavigationEnv``,
    whose keyword parameters are all accepted.

    Reset options: those of ``NavigationEnv`` plus ``target_velocities`` [M, 2] (m/s); each
    target then keeps the speed it was given. Random targets spawn without touching each other
    and head in uniformly random directions.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "tdec_dynamic_targets", "render_modes": []}
    _target_velocities_observed = True

    def __init__(self, num_agents: int = 4, target_speed: float = 0.5, **navigation_params: Any) -> None:
        if target_speed < 0.0:
            raise ValueError(f"target_speed must be non-negative, got {target_speed}")
        self.target_speed = target_speed
        self._targets = BodyBatch()
        super().__init__(num_agents=num_agents, **navigation_params)

    def _reset_targets(self, options: dict[str, Any]) -> None:
        m, r = self.num_targets, self.target_radius
        limit = self.half_extent - r
        positions = option_array(options, "target_positions", m, limit)
        if positions is None:
            positions = sample_separated(self._rng, m, limit, 2.0 * r)
        velocities = option_array(options, "target_velocities", m, math.inf)
        if velocities is None:
            heading = self._rng.uniform(0.0, 2.0 * math.pi, m)
            velocities = self.target_speed * np.stack([libm(math.cos, heading), libm(math.sin, heading)], axis=1)
        self._target_space = room_space(self.half_extent, 1.0, 0.01 * r)
        shapes = add_discs(self._target_space, positions, velocities, r, 1.0, 1.0, TARGET_COLLISION_TYPE)
        self._targets.bind(self._target_space, [s.body for s in shapes])
        self._target_speeds = np.hypot(velocities[:, 0], velocities[:, 1])
        self._target_pos, self._target_vel = self._targets.state()

    def _advance(self, h: float) -> None:
        super()._advance(h)
        self._target_space.step(h)
        pos, vel = self._targets.state()
        speed = np.hypot(vel[:, 0], vel[:, 1])
        if np.abs(speed - self._target_speeds).max() > 1e-12 * (1.0 + self.target_speed):
            vel *= (self._target_speeds / np.maximum(speed, 1e-300))[:, None]
            self._targets.set_velocities(vel)
        self._target_pos, self._target_vel = pos, vel
