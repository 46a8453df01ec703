"""When a world may step and on what: the flow control against its trainer, the action timeout, the watchdog.

The world node turns messages and timers into calls of these two classes, and publishes what they
decide (``world/status``); the rules themselves live here, tested headless:

- ``FlowControl``: the world holds its next step while its trainer is more than ``max_lag`` steps
  behind, and, for an on-policy trainer, once it has taken the steps the trainer granted it (its
  share of the rollout). Without a trainer on the graph it never holds.
- ``StepDeadline``: a step whose actions are not all in after ``timeout`` seconds is taken with
  zero actions for the missing robots, but only seconds in which the world itself ran count: a
  world paused by its own machine (a loaded CPU, SIGSTOP) does not blame the agents, whose answers
  wait in its queue, for its own pause.
- ``CommandWatchdog`` (realtime): a robot whose commands stop for ``timeout`` seconds gets a zero
  command until they resume.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import Enum

TRAINER_LAG = "trainer_lag"  # held: the trainer is more than max_lag steps behind
GRANT = "grant"  # held: an on-policy trainer's granted share is used up


class WorldState(Enum):
    """Where the world is in its life; exactly one at a time (``world/status`` carries the value)."""

    WAITING = "waiting"  # lockstep: agents or required subscribers not matched yet
    STEPPING = "stepping"  # collecting actions / stepping at the rate
    HELD = "held"  # lockstep: the next observations wait until the trainer catches up or grants again
    INACTIVE = "inactive"  # lifecycle: deactivated, the episode and its step kept
    FINISHED = "finished"  # max_episodes done; the node exits


@dataclass
class FlowControl:
    """The world's view of its trainer: how far behind it is, what it granted, and whether to hold.

    A (re)started trainer counts from the step at which it connected, until its first report (sent
    when it joins, once its experience topics are matched): the count runs from that report on, so
    steps taken while its subscriptions were still matching, which it never received, do not hold
    the world for ever. A trainer that stops (SIGSTOP) counts as connected until DDS declares it
    gone (the participant lease, 20 s by default in Fast DDS), so it holds the world that long, then
    the world runs free. A trainer restarted within that lease adds a publisher (``watch``).
    """

    max_lag: int
    transitions: int = 0  # as the connected trainer reports them since it started
    baseline: int = 0  # steps_done from which that count runs: its connection, then its first report
    publishers: int = 0  # publishers of the trainer's progress, as last seen
    reported: bool = False  # the newest trainer has sent its first count (at its join)
    granted_until: int | None = None  # steps_done at which an on-policy trainer's latest grant runs out

    def watch(self, progress_publishers: int, grant_publishers: int, steps_done: int) -> None:
        """Count from now when a trainer joins (the progress topic gained a publisher; the old one's may still be
        there, within its lease); forget a grant whose trainer is gone."""
        if progress_publishers > self.publishers:
            self.baseline, self.transitions, self.reported = steps_done, 0, False
        self.publishers = progress_publishers
        if grant_publishers == 0:
            self.granted_until = None

    def on_progress(self, transitions: int, steps_done: int) -> bool:
        """The trainer has learned from ``transitions`` steps; True when it is a (re)join: the count runs from now.

        A first count, or one that fell (a new trainer whose publisher replaced the old one's between two
        looks), means the trainer counts from its join, which is now.
        """
        joined = not self.reported or transitions < self.transitions
        if joined:
            self.baseline = steps_done - transitions
        self.transitions, self.reported = transitions, True
        return joined

    def on_grant(self, steps: int, steps_done: int) -> None:
        """An on-policy trainer grants ``steps`` more, counted from this world's own step count (no count has to
        agree with the trainer's)."""
        self.granted_until = steps_done + steps

    def lag(self, steps_done: int) -> int:
        """Steps the connected trainer has not learned from yet (0 without a trainer)."""
        return steps_done - self.baseline - self.transitions if self.publishers else 0

    def hold_reason(self, steps_done: int) -> str | None:
        """Why the next step must wait (``TRAINER_LAG`` or ``GRANT``), or None: it may go."""
        if self.max_lag <= 0:
            return None
        if self.lag(steps_done) > self.max_lag:
            return TRAINER_LAG
        if self.granted_until is not None and steps_done >= self.granted_until:
            return GRANT
        return None


@dataclass
class StepDeadline:
    """The lockstep action timeout, counted in the world's own running time.

    ``check(now)`` is called from a periodic timer of ``period`` seconds. A gap between two checks of
    more than ``stall_after`` seconds means the world itself did not run (the executor never got to
    its timers): that gap does not count against the step, so the actions the agents sent meanwhile,
    queued and not yet read, are read before any robot is zero-filled.
    """

    period: float
    opened: float = 0.0  # when the step opened (monotonic seconds), moved on by the world's own pauses
    last_check: float | None = None
    stalled: float = 0.0  # seconds of the world's own pauses seen, over its life (reported)

    @property
    def stall_after(self) -> float:
        return max(4.0 * self.period, 0.25)

    def open(self, now: float) -> None:
        self.opened, self.last_check = now, now

    def check(self, now: float, timeout: float) -> bool:
        """Whether the open step has waited ``timeout`` seconds of the world's running time."""
        if self.last_check is not None and (gap := now - self.last_check) > self.stall_after:
            self.opened += gap  # the world was paused: its agents were not late
            self.stalled += gap
        self.last_check = now
        return now - self.opened > timeout


@dataclass
class CommandWatchdog:
    """The realtime world's rule for a robot whose commands stop: after ``timeout`` seconds without an Action or
    a cmd_vel, its command is zeroed (the step takes a zero action) until a new one comes."""

    timeout: float
    last_heard: dict[int, float] = field(default_factory=dict)

    def heard(self, robot: int, now: float) -> None:
        self.last_heard[robot] = now

    def silent(self, robots: Iterable[int], now: float) -> list[int]:
        """The robots whose latest command is older than the timeout (or that never sent one)."""
        return [r for r in robots if now - self.last_heard.get(r, -math.inf) > self.timeout]
