"""Which robot actions the world accepts for a step: validation and lockstep bookkeeping, ROS-free.

The world node hands every incoming action to an ``ActionGate``; the gate decides, by documented
rules, whether it is used, clipped or rejected, so that bad input can never crash the world or
corrupt an episode:

- an action for another episode, or for a step other than the one being collected, is rejected
  (``stale`` if older, ``future`` if newer) -- in realtime mode any step up to the current one is
  accepted and the latest wins, unless it is more than ``max_age`` steps old (the world sets the
  watchdog timeout's worth: an agent that resumes after a stop does not replay its queue);
- a second action from the same robot for the same step is rejected (``duplicate``): the first
  one counts, so a flood cannot change what was taken;
- a wrong length, a non-finite value, an unknown robot id, or (discrete worlds) a non-integer or
  out-of-range index is rejected; a finite continuous value outside [low, high] is clipped and
  counted as ``clipped``. These are checked before the timing, so the reason given is the most
  specific one.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from gymnasium import spaces

ACCEPTED = "accepted"
CLIPPED = "clipped"


def applied_action(values: np.ndarray, action_space: spaces.Box | spaces.Discrete) -> tuple[np.ndarray | None, str]:
    """The action the world applies for the robot's ``values``, with the verdict; ``None`` when it refuses.

    The one statement of the world's action rules (index checks, length, finiteness, clipping):
    the ActionGate applies it to what robots send, and the trainer to what it stores as taken, so
    both always agree on the action that moved the robot.
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    if isinstance(action_space, spaces.Discrete):
        if values.shape != (1,):
            return None, "wrong_length"
        if not np.isfinite(values[0]):
            return None, "not_finite"
        index = values[0]
        if index != int(index) or not 0 <= index < action_space.n:
            return None, "bad_index"
        return np.int64(index), ACCEPTED
    if values.shape != action_space.shape:
        return None, "wrong_length"
    if not np.isfinite(values).all():
        return None, "not_finite"
    clipped = np.clip(values, action_space.low, action_space.high)
    verdict = CLIPPED if (clipped != values).any() else ACCEPTED
    return clipped.astype(action_space.dtype), verdict


@dataclass
class ActionGate:
    """Collects one action per robot for the step being decided, as the lockstep world needs."""

    robot_ids: tuple[int, ...]
    action_space: spaces.Box | spaces.Discrete
    latest_wins: bool = False  # realtime mode: keep each robot's newest action of this episode
    max_age: int | None = None  # realtime mode: an action more than this many steps old is stale
    episode: int = 0
    step: int = 0
    counts: Counter[str] = field(default_factory=Counter)
    _actions: dict[int, np.ndarray] = field(default_factory=dict)
    _steps: dict[int, int] = field(default_factory=dict)

    def open(self, episode: int, step: int) -> None:
        """Start collecting for (episode, step); in lockstep, earlier actions are dropped."""
        if not self.latest_wins or episode != self.episode:
            self._actions.clear()
            self._steps.clear()
        self.episode, self.step = episode, step

    def offer(self, robot_id: int, episode: int, step: int, data: np.ndarray) -> str:
        """Judge one incoming action; returns ``accepted``, ``clipped`` or the rejection reason."""
        verdict = self._judge(robot_id, episode, step, data)
        self.counts[verdict] += 1
        return verdict

    def _judge(self, robot_id: int, episode: int, step: int, data: np.ndarray) -> str:
        # The most specific reason first: what is wrong with the action itself, then its timing (an
        # action sent with a default header, episode 0 step 0, is usually malformed as well).
        if robot_id not in self.robot_ids:
            return "unknown_robot"
        action, verdict = applied_action(data, self.action_space)
        if action is None:
            return verdict
        if episode != self.episode:
            return "stale" if episode < self.episode else "future"
        if step > self.step:
            return "future"
        if self.latest_wins:
            if step < self._steps.get(robot_id, -1) or (self.max_age is not None and self.step - step > self.max_age):
                return "stale"
        elif step < self.step:
            return "stale"
        elif robot_id in self._actions:
            return "duplicate"
        self._actions[robot_id] = action
        self._steps[robot_id] = step
        return verdict

    @property
    def complete(self) -> bool:
        """Every robot's action for the current step has arrived (lockstep may advance)."""
        return len(self._actions) == len(self.robot_ids)

    def missing(self) -> list[int]:
        return [rid for rid in self.robot_ids if rid not in self._actions]

    def drop(self, robot_id: int) -> None:
        """Forget a robot's held action (realtime watchdog: its commands stopped)."""
        self._actions.pop(robot_id, None)

    def zero_action(self) -> np.ndarray:
        """The action a robot gets when its own is missing: no force, or 'wait' on the grid."""
        if isinstance(self.action_space, spaces.Discrete):
            return np.int64(self.action_space.n - 1)
        return np.zeros(self.action_space.shape, dtype=self.action_space.dtype)

    def take(self) -> tuple[dict[int, np.ndarray], list[int]]:
        """Actions for every robot (zero-filled where missing) and the ids that were missing."""
        missing = self.missing()
        actions = {rid: self._actions.get(rid, self.zero_action()) for rid in self.robot_ids}
        return actions, missing
