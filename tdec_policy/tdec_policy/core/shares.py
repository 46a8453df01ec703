"""When an on-policy trainer fed by several worlds updates: each world's share of the rollout, ROS-free.

Synchronous PPO over a graph: each fleet's world is granted a share of the next rollout, takes it and
holds. The update runs once every joined fleet has sent its share, or has sent nothing for
``timeout`` seconds since its latest transition or grant (a stopped world, a missed step): a fleet that
stalls holds nobody but itself. A full rollout store cannot wait. The trainer node turns messages
and timers into these calls and publishes what they decide (grants, weights, the short-update counts
in each fleet's TrainingStats); the rule itself lives here, tested headless.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import Enum


@dataclass
class FleetShare:
    """One fleet's part of the rollout."""

    left: int = 0  # transitions of the granted share not received yet
    last_heard: float = 0.0  # time of this fleet's latest transition, or of its latest grant
    short_updates: int = 0  # updates made without the rest of this fleet's share


class Verdict(Enum):
    WAIT = "wait"  # a pending fleet may still send its share
    REGRANT = "regrant"  # nothing collected at all: grant the silent fleets again, no update
    UPDATE = "update"  # update now, then grant every joined fleet its next share


@dataclass(frozen=True)
class Decision:
    verdict: Verdict
    pending: tuple[str, ...] = ()  # fleets whose share is not complete (regranted, or updated without)


@dataclass
class RolloutShares:
    """The shares of every fleet and the rule that decides the next on-policy update."""

    share: int  # steps granted to each fleet per rollout: ceil(rollout steps / fleets)
    timeout: float  # seconds a pending fleet may be silent before the update goes ahead without it
    fleets: dict[str, FleetShare] = field(default_factory=dict)

    def of(self, fleet: str) -> FleetShare:
        return self.fleets.setdefault(fleet, FleetShare())

    def grant(self, fleet: str, now: float) -> int:
        """Grant ``fleet`` its next share; returns the steps granted."""
        share = self.of(fleet)
        share.left, share.last_heard = self.share, now
        return self.share

    def heard(self, fleet: str, now: float) -> None:
        """``fleet`` delivered transitions: it is alive."""
        self.of(fleet).last_heard = now

    def took(self, fleet: str, by_current_policy: bool) -> None:
        """One transition of ``fleet`` came in. A step of the share before (in flight during the update) does not
        count, so the counts realign at every share instead of shifting."""
        if by_current_policy:
            self.of(fleet).left -= 1

    def share_done(self, fleet: str) -> bool:
        """The share's last step is the one still to come: its transition needs the next step (a_{t+1}, s_{t+1}),
        which the world takes only after the update, so the share is as complete as it gets."""
        return self.of(fleet).left <= 1

    def close(self, fleet: str) -> None:
        self.of(fleet).left = 0

    def decide(self, joined: Iterable[str], now: float, store_full: bool, collected: bool) -> Decision:
        """Whether to update now, wait, or only grant again; counts the short updates it decides on."""
        joined = list(joined)
        pending = tuple(name for name in joined if self.of(name).left > 0)
        if not store_full and any(now - self.of(name).last_heard < self.timeout for name in pending):
            return Decision(Verdict.WAIT, pending)
        if not collected:  # agents still loading, every world stopped, or every step dropped
            return Decision(Verdict.REGRANT, pending)
        for name in pending:
            self.of(name).short_updates += 1
        return Decision(Verdict.UPDATE, pending)
