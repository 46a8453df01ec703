"""A free robot's velocity over one world step, and its inverse: the documented force <-> velocity map.

The navigation worlds move a disc robot of mass m by a force ``force_gain * a`` (a in [-1, 1] per
axis) held for one step of ``dt`` seconds, made of S = ``substeps`` pymunk substeps of h = dt / S.
pymunk integrates each substep as ``v <- d * v + (F / m) * h`` with the space's damping
d = (1 - damping) ** (1 / S) (``damping`` is the fraction of velocity lost per step without force,
MPE's convention). Over one step, for a robot touching nothing:

    v(t + dt) = (1 - damping) * v(t) + B * a,    B = (force_gain / m) * h * (1 - d**S) / (1 - d)

(B = force_gain * dt / m without damping). With the paper's values (gain 5, m = 1 kg, damping 0.25,
dt = 0.1 s, S = 4) B = 0.450 m/s per unit action and the top speed is B / damping = 1.80 m/s.

Both directions are used:

* ``velocity_after`` -- the deploy node turns its policy's force action into the velocity the robot
  would have at the end of the step in the world it was trained in, and sends that as cmd_vel;
* ``action_for`` -- the world tracks a cmd_vel with the force that reaches it in one step (deadbeat
  velocity control), clipped to the force limit: ``a = clip((v_cmd - (1 - damping) * v) / B, -1, 1)``,
  i.e. ``force = force_gain * a``. Applied to ``velocity_after``'s output it gives back the action.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HolonomicDynamics:
    """The one-step velocity response of a navigation robot (see the module docstring)."""

    force_gain: float
    mass: float
    damping: float
    dt: float
    substeps: int

    @property
    def keep(self) -> float:
        """Fraction of velocity kept over one step without force (1 - damping)."""
        return 1.0 - self.damping

    @property
    def gain(self) -> float:
        """B: velocity added over one step per unit of action, in m/s."""
        h = self.dt / self.substeps
        if self.damping == 0.0:
            return self.force_gain / self.mass * self.dt
        d = self.keep ** (1.0 / self.substeps)
        return self.force_gain / self.mass * h * (1.0 - self.keep) / (1.0 - d)

    @property
    def top_speed(self) -> float:
        """Steady speed per axis under full action (infinite without damping)."""
        return self.gain / self.damping if self.damping > 0.0 else float("inf")

    def velocity_after(self, velocity: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The velocity after one step from ``velocity`` under ``action`` (clipped to [-1, 1])."""
        return self.keep * np.asarray(velocity, np.float64) + self.gain * np.clip(action, -1.0, 1.0)

    def action_for(self, velocity: np.ndarray, command: np.ndarray) -> np.ndarray:
        """The action that brings ``velocity`` to ``command`` in one step, clipped to [-1, 1]."""
        needed = (np.asarray(command, np.float64) - self.keep * np.asarray(velocity, np.float64)) / self.gain
        return np.clip(needed, -1.0, 1.0)
