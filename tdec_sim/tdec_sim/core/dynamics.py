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

Differential-drive robots (unicycles) cannot follow a planar velocity directly: ``unicycle_command``
is the one law that turns the velocity a holonomic policy asks for into a forward speed and a turn
rate, used by the differential scenarios headless and by the deploy node alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable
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


DRIVES = ("holonomic", "differential")


@dataclass(frozen=True)
class UnicycleLimits:
    """A differential-drive robot's command limits and the heading gain of ``unicycle_command``.

    Defaults: the holonomic robot's top speed (1.8 m/s, so both drives cover the room alike), an
    angular limit of 4 rad/s (a Clearpath Jackal's) and a heading gain of 5 /s, which halves the
    heading error at each 10 Hz step and stays stable (|1 - gain * dt| < 1) at any rate above 2.5 Hz.
    """

    max_linear_speed: float = 1.8
    max_angular_speed: float = 4.0
    heading_gain: float = 5.0

    def __post_init__(self) -> None:
        if min(self.max_linear_speed, self.max_angular_speed, self.heading_gain) <= 0.0:
            raise ValueError(f"unicycle limits and heading gain must be positive, got {self}")


def libm(fn: Callable[..., float], *arrays: np.ndarray) -> np.ndarray:
    """``fn`` of the C library (``math.cos``, ``math.atan2``, ...) element by element, as float64.

    numpy's own loops for cos, sin and arctan2 on AVX-512 machines (SVML) may differ from libm in
    the last bit, and a robot's heading steers its whole episode; tdec's rollouts give the same bits
    on every CPU, so the few angles per step go through libm.
    """
    flat = [np.asarray(a, np.float64).ravel() for a in arrays]
    return np.array([fn(*v) for v in zip(*flat, strict=True)], np.float64).reshape(np.shape(arrays[0]))


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles in [-pi, pi)."""
    return (np.asarray(angle, np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def unicycle_command(desired_velocity: np.ndarray, heading: np.ndarray,
                     limits: UnicycleLimits) -> tuple[np.ndarray, np.ndarray]:
    """The (v, omega) that steer unicycles at ``heading`` [N] (rad) towards planar velocities [N, 2].

    The law shared by the differential-drive scenarios and the deploy node, so that a policy
    trained on holonomic robots (which outputs a planar velocity) drives unicycles the same way
    headless and over ROS. With e the heading error (direction of the desired velocity minus the
    heading, wrapped to [-pi, pi)):

        v = min(|v_des| * max(cos e, 0), max_linear_speed)     (forward only: no reverse)
        omega = clip(heading_gain * e, -max_angular_speed, max_angular_speed)

    A robot facing more than 90 degrees away turns on the spot; a zero desired velocity gives (0, 0).
    """
    desired = np.asarray(desired_velocity, np.float64).reshape(-1, 2)
    speed = np.hypot(desired[:, 0], desired[:, 1])
    error = np.where(speed > 0.0, wrap_angle(libm(math.atan2, desired[:, 1], desired[:, 0]) - heading), 0.0)
    linear = np.minimum(speed * np.maximum(libm(math.cos, error), 0.0), limits.max_linear_speed)
    angular = np.clip(limits.heading_gain * error, -limits.max_angular_speed, limits.max_angular_speed)
    return linear, angular
