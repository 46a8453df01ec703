"""Target velocities from a stream of stamped target positions, for policies that observe them (simulation C).

A robot stack publishes where the targets are (a ``PoseArray``), not how fast they move. Each new
array's velocities are the backward finite difference over the header stamps,
``(p_k - p_{k-1}) / (t_k - t_{k-1})``, with the previous accepted array. What an array gets:

* the first one (and the first after a restart): its positions are taken, the velocities are
  unknown until the next one;
* a stamp equal to the last accepted one (``duplicate``) or older (``reordered``): rejected,
  counted; positions and velocities keep their last values;
* an array older than ``max_age`` seconds when it arrives (``stale``; ``max_age`` 0 disables the
  check): rejected the same way;
* a target that would have moved faster than ``max_speed`` (``jump``: a new episode or a swapped
  target, not motion): its position is taken, its velocity keeps its last estimate; counted once
  per array;
* a different number of targets (``count``): taken as a first array.

A stamp more than ``restart_gap`` seconds before the last accepted one is no reordering but a
source that restarted its time (a simulator's reset): the history is forgotten and the array taken
as a first one (``restart``), so the stream after it is not rejected as reordered forever.
Everything is in seconds, metres and m/s; the caller logs the reasons ``update`` returns.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

REJECTIONS = ("duplicate", "reordered", "stale")


class TargetVelocityEstimator:
    """Positions and finite-difference velocities [M, 2] of the latest accepted target array."""

    def __init__(self, max_speed: float, max_age: float = 0.0, restart_gap: float = 1.0) -> None:
        if max_speed <= 0.0 or max_age < 0.0 or restart_gap <= 0.0:
            raise ValueError(f"max_speed and restart_gap must be positive and max_age non-negative, got "
                             f"{max_speed}, {restart_gap}, {max_age}")
        self.max_speed = max_speed
        self.max_age = max_age
        self.restart_gap = restart_gap
        self.stamp: float | None = None
        self.positions: np.ndarray | None = None
        self.velocities: np.ndarray | None = None  # None until two arrays were accepted
        self.counts: Counter[str] = Counter()

    def update(self, stamp: float, positions: np.ndarray, now: float) -> str:
        """Offer the array stamped ``stamp`` on arrival at ``now``; returns "" if accepted, else why not.

        Accepted with a ``jump`` returns "jump" too: the positions are taken all the same.
        """
        positions = np.asarray(positions, np.float64).reshape(-1, 2)
        if self.stamp is not None and stamp < self.stamp - self.restart_gap:
            self.counts["restart"] += 1
            self.stamp = self.positions = self.velocities = None
        elif self.max_age > 0.0 and now - stamp > self.max_age:  # a restarted source's clock may lag: no check
            return self._reject("stale")
        if self.stamp is not None and stamp <= self.stamp:
            return self._reject("duplicate" if stamp == self.stamp else "reordered")
        verdict = ""
        if self.positions is None or len(positions) != len(self.positions):
            if self.positions is not None:
                self.counts["count"] += 1
            self.velocities = None
        else:
            velocities = (positions - self.positions) / (stamp - self.stamp)
            jumped = np.hypot(velocities[:, 0], velocities[:, 1]) > self.max_speed
            if jumped.any():
                self.counts["jump"] += 1
                verdict = "jump"
                velocities[jumped] = 0.0 if self.velocities is None else self.velocities[jumped]
            self.velocities = velocities
        self.counts["accepted"] += 1
        self.stamp, self.positions = stamp, positions
        return verdict

    def _reject(self, reason: str) -> str:
        self.counts[reason] += 1
        return reason
