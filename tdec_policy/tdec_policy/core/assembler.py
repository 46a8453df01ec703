"""Joint transitions from per-robot message streams, aligned by (episode, step); ROS-free.

The trainer receives, for every robot i, the observation s^i_t, the action a^i_t and the reward
vector r^i_{t+1} as separate messages, in no guaranteed order across topics. A transition t is
complete when slot t holds every robot's observation, action and reward, and slot t+1 every
robot's observation and -- unless the episode ended at t -- every robot's action a_{t+1} (stored as
``next_act``; the critic targets use it as the peers' next actions under
``peer_next_actions="replay"``), confirmed by the reward r_{t+2}: when the world zero-filled a
robot's missing action, its RewardVector says so, and the zero action is what is stored, not
whatever the robot sends late.

Accounting, so that loss is visible rather than silent:
- ``missing``: a slot still incomplete after ``max_lag`` further messages arrived is dropped;
- ``skipped``: the same for a slot before the first transition assembled: a trainer that joins a
  running world (or starts after it) cannot have what was published before it subscribed, and
  its topics match one by one; once one transition is complete, every topic is delivering;
- ``misaligned``: a message for a step already assembled, a repeated one, one whose robot id or
  sizes do not fit, is counted and ignored; ``rejected`` counts them by reason, and ``on_reject``
  (when given) hears each one, so a node can say what it refused rather than only how many.

Each action keeps the weights version and log-probability it came with (``Action.policy_version``,
``Action.log_prob``), so an on-policy trainer can tell which transitions its current policy took; a
zero-filled action has version ``ZERO_FILLED`` and no log-probability.
"""

from __future__ import annotations

from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

ZERO_FILLED = -1  # the policy version of an action the world zero-filled (the robot's never came in time)


@dataclass
class Transition:
    """One joint transition; ``next_act`` is None when the episode was truncated after it.

    A truncated episode has no a_{t+1}: the trainer fills in its actors' outputs at s'_T and
    bootstraps; a terminated one needs no next action at all (zeros, no bootstrap).
    """

    episode: int
    step: int
    obs: np.ndarray  # [N, D]
    act: np.ndarray  # [N, A]
    reward: np.ndarray  # [N, M]
    next_obs: np.ndarray  # [N, D]
    next_act: np.ndarray | None  # [N, A]
    terminated: bool
    done: bool
    policy_versions: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # [N] of act
    log_probs: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [N] of act, NaN where not sent


@dataclass
class _Slot:
    created: int
    obs: dict[int, np.ndarray] = field(default_factory=dict)
    act: dict[int, np.ndarray] = field(default_factory=dict)
    act_meta: dict[int, tuple[int, float]] = field(default_factory=dict)  # robot -> (policy version, log-prob)
    reward: dict[int, np.ndarray] = field(default_factory=dict)
    done: bool = False
    terminated: bool = False
    emitted: bool = False  # the transition starting here was assembled (or, terminal slot, none exists)
    predecessor_emitted: bool = False  # the transition ending here was assembled (or step 0)


class TransitionAssembler:
    """Buffers messages per (episode, step) slot and emits transitions as soon as they are complete."""

    def __init__(self, num_agents: int, obs_dim: int, act_dim: int, num_tasks: int, max_lag: int = 5000,
                 on_reject: Callable[[str, str], None] | None = None) -> None:
        """``on_reject(reason, what)`` is called for every message counted misaligned."""
        self.robots = tuple(range(1, num_agents + 1))
        self.obs_dim, self.act_dim, self.num_tasks = obs_dim, act_dim, num_tasks
        self.max_lag = max_lag
        self.slots: OrderedDict[tuple[int, int], _Slot] = OrderedDict()
        self.assembled: set[tuple[int, int]] = set()  # recent keys already emitted, to spot late repeats
        self.received = 0
        self.missing = 0
        self.skipped = 0
        self.rejected: Counter[str] = Counter()  # misaligned messages by reason
        self.on_reject = on_reject
        self.emitted = 0
        self.first_emitted: tuple[int, int] | None = None

    @property
    def misaligned(self) -> int:
        """Messages counted and ignored, over every reason."""
        return self.rejected.total()

    # -- intake -------------------------------------------------------------------------------

    def add_observation(self, robot: int, episode: int, step: int, data: np.ndarray) -> list[Transition]:
        return self._add("obs", robot, episode, step, np.asarray(data, np.float32), self.obs_dim)

    def add_action(self, robot: int, episode: int, step: int, data: np.ndarray, policy_version: int = 0,
                   log_prob: float = float("nan")) -> list[Transition]:
        return self._add("act", robot, episode, step, np.asarray(data, np.float32), self.act_dim,
                         meta=(int(policy_version), float(log_prob)))

    def add_reward(self, robot: int, episode: int, step: int, rewards: np.ndarray, done: bool,
                   terminated: bool, action_missing: bool = False) -> list[Transition]:
        """``done``/``terminated``/``action_missing`` are the RewardVector's flags.

        ``action_missing``: the world applied a zero action for this robot, so zero is the action
        stored as taken; the robot's own action, early or late, is discarded.
        """
        if action_missing:
            slot = self.slots.get((episode, step))
            if slot is not None and robot in slot.act:
                del slot.act[robot]
                self.reject("overridden by the world's zero action", "act", robot, episode, step)
        return self._add("reward", robot, episode, step, np.asarray(rewards, np.float32), self.num_tasks,
                         ends=(done, terminated), zero_action=action_missing)

    def _add(self, kind: str, robot: int, episode: int, step: int, data: np.ndarray, size: int,
             ends: tuple[bool, bool] = (False, False), zero_action: bool = False,
             meta: tuple[int, float] = (0, float("nan"))) -> list[Transition]:
        self.received += 1
        key = (episode, step)
        slot = self.slots.get(key)
        if robot not in self.robots:
            self.reject("unknown robot id", kind, robot, episode, step)
            return []
        if data.shape != (size,):
            self.reject(f"size {data.shape} instead of ({size},)", kind, robot, episode, step)
            return []
        if slot is None and key in self.assembled:
            self.reject("its step was already assembled or dropped", kind, robot, episode, step)
            return []
        if slot is None:
            slot = self.slots[key] = _Slot(created=self.received, predecessor_emitted=step == 0)
        store = getattr(slot, kind)
        if robot in store:
            self.reject("a repeat", kind, robot, episode, step)
            return []
        store[robot] = data
        if kind == "act":
            slot.act_meta[robot] = meta
        if zero_action:
            slot.act[robot] = np.zeros(self.act_dim, np.float32)
            slot.act_meta[robot] = (ZERO_FILLED, float("nan"))
        slot.done |= ends[0]
        slot.terminated |= ends[1]
        ready = self._emit_ready(episode, step - 1) + self._emit_ready(episode, step)
        self._expire()
        return ready

    def reject(self, reason: str, kind: str, robot: int, episode: int, step: int) -> None:
        """Count one misaligned message (also for refusals made before intake, such as an invalid action)."""
        self.rejected[reason] += 1
        if self.on_reject is not None:
            self.on_reject(reason, f"{kind} of robot {robot} for episode {episode}, step {step}")

    # -- assembly -----------------------------------------------------------------------------

    def _full(self, part: dict[int, np.ndarray]) -> bool:
        return len(part) == len(self.robots)

    def _stack(self, part: dict[int, np.ndarray]) -> np.ndarray:
        return np.stack([part[r] for r in self.robots])

    def _emit_ready(self, episode: int, step: int) -> list[Transition]:
        """Emit transition (episode, step) if everything it needs has arrived."""
        if step < 0:
            return []
        now, nxt = self.slots.get((episode, step)), self.slots.get((episode, step + 1))
        if now is None or nxt is None or now.emitted or not (self._full(now.obs) and self._full(now.act)
                                              and self._full(now.reward) and self._full(nxt.obs)):
            return []
        # a_{t+1} is final only once the world confirmed it with r_{t+1} (it may have zero-filled it).
        if not now.done and not (self._full(nxt.act) and self._full(nxt.reward)):
            return []
        next_act = None
        if now.terminated:
            next_act = np.zeros((len(self.robots), self.act_dim), np.float32)
        elif not now.done:
            next_act = self._stack(nxt.act)
        meta = [now.act_meta[r] for r in self.robots]
        transition = Transition(episode, step, self._stack(now.obs), self._stack(now.act), self._stack(now.reward),
                                self._stack(nxt.obs), next_act, now.terminated, now.done,
                                policy_versions=np.array([v for v, _ in meta], np.int64),
                                log_probs=np.array([lp for _, lp in meta]))
        now.emitted = True
        if self.first_emitted is None:
            self.first_emitted = (episode, step)
        nxt.predecessor_emitted = True
        nxt.emitted |= now.done  # no transition starts at the episode's terminal observation
        for key, slot in (((episode, step), now), ((episode, step + 1), nxt)):
            if slot.emitted and slot.predecessor_emitted:  # used as both start and end: done with it
                del self.slots[key]
                self._remember(key)
        self.emitted += 1
        return [transition]

    def _remember(self, key: tuple[int, int]) -> None:
        self.assembled.add(key)
        if len(self.assembled) > 4 * self.max_lag:
            self.assembled = set(sorted(self.assembled)[-2 * self.max_lag:])

    def _expire(self) -> None:
        """Drop slots that stayed incomplete while ``max_lag`` newer messages arrived: they are lost."""
        while self.slots:
            key, slot = next(iter(self.slots.items()))
            if self.received - slot.created <= self.max_lag:
                return
            del self.slots[key]
            self._remember(key)
            if not slot.emitted:
                if self.first_emitted is not None and key < self.first_emitted:
                    self.skipped += 1
                else:
                    self.missing += 1
            successor = self.slots.get((key[0], key[1] + 1))
            if successor is not None:  # its predecessor is gone for good
                successor.predecessor_emitted = True
                if successor.emitted:
                    del self.slots[(key[0], key[1] + 1)]
                    self._remember((key[0], key[1] + 1))
