"""The `trainer` node: learns the decomposed critics from experience streamed over DDS.

`ros2 run tdec_policy trainer --ros-args --params-file trainer.yaml`. It subscribes every robot's
observation, action and RewardVector, aligns them by (episode, step) into joint transitions
(``TransitionAssembler``), and trains ``madpg_tdec`` (or the holistic ``madpg``), or the on-policy
``mappo_tdec`` (``mappo``), with the same learner the headless ``tdec train`` uses. Every
``weights_period`` seconds it sends each agent its actor (versioned, latched), publishes
TrainingStats, and every ``checkpoint_period`` seconds (and at shutdown) writes a checkpoint it
resumes from after a restart.

Several fleets, one learner (``fleets:=[fleet1, fleet2]``): each fleet is a namespace relative to
the trainer's own, holding one world and its agents. Each fleet's messages go to an assembler of
its own (a fleet's episode and step numbers are its own, and a lost or foreign message is counted
against that fleet only), every fleet's transitions go into the one replay, every fleet gets the
same weights, and each fleet's world hears its own progress (``<fleet>/trainer/progress``), so a
fleet that stalls or dies holds nobody but itself. Per fleet, ``<fleet>/trainer/stats`` reports
its counts; ``trainer/stats`` reports the sums. The default ``[""]`` is the one fleet in the
trainer's own namespace, as before.

On-policy learners (``mappo_tdec``, ``mappo``) learn only from transitions their current policy took:
the weights carry the policy's std, each exploring agent sends its unclipped Gaussian sample with
its log-probability and the weights' version, and a transition is learned from only when every
robot's action has the current version and a log-probability that matches the trainer's (within
``LOG_PROB_TOLERANCE``). The others are counted (``off_policy_dropped``) and skipped. Flow control
keeps them few, as synchronous PPO does with its rollout workers: each world is granted a share of
the rollout (``ceil(ppo_rollout_steps / fleets)`` steps, on ``<fleet>/trainer/steps_granted``), takes
it and holds. Once every fleet's share is in (or a fleet has assembled nothing for ``share_timeout``
seconds: a stopped world, a missed step), the trainer updates, publishes the new weights, then the
next grants; so no world steps while the policy changes. A share counts the steps the current policy
took, so a step of the share before (in flight) realigns the counts instead of shifting them. What
is dropped: a share's last step when it ends within an episode (its transition needs the next step,
taken after the update; GAE is cut there and bootstraps from V(s')), and any step an agent took
before its new weights arrived. GAE runs over the rollout in storage order, so each fleet's steps
are stored an episode (or an unbroken run of on-policy steps, or its share) at a time, ending in a
cut. A trainer resumed from a checkpoint older than the agents' weights (a crash between checkpoints)
would see only "newer" versions and never learn again: it numbers its weights past theirs instead.

Off-policy updates follow the update-to-data ratio ``utd``: each assembled transition owes ``utd`` updates,
done before the next message is taken, so the achieved ratio equals the parameter. A trainer
slower than the world loses nothing: it reads with KEEP_ALL queues, and the world's flow control
(`max_trainer_lag`, on by default) holds the world before the writers' bounded histories could
overwrite anything it has not received (see the README's QoS section).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from std_msgs.msg import UInt64

from tdec_msgs.msg import Action, ActorWeights, Observation, RewardVector, TrainingStats
from tdec_policy.core.algos import ROS_TRAINABLE, algo_info, check_reads, make_algo
from tdec_policy.core.assembler import ZERO_FILLED, Transition, TransitionAssembler
from tdec_policy.core.checkpoint import CHECKPOINT_NAME, load_checkpoint, restore_learner, save_learner
from tdec_policy.core.config import AlgoConfig, TrainConfig, field_docs, online_defaults
from tdec_policy.core.shares import RolloutShares, Verdict
from tdec_policy.core.spec import spec_from_env
from tdec_policy.ros.weights_msg import pack_actor
from tdec_sim.core.action_gate import applied_action
from tdec_sim.core.scenarios import make_env
from tdec_sim.ros.managed import ManagedNode
from tdec_sim.ros.plumbing import (
    GRANT_QOS,
    PROGRESS_QOS,
    STATS_QOS,
    TRAINER_GRANT,
    TRAINER_PROGRESS,
    TRAINER_QOS,
    TRAINER_STATS,
    WEIGHTS_QOS,
    OneOf,
    Param,
    PublishGuard,
    Range,
    RateLimitedLog,
    StartupError,
    as_numpy,
    create_node_or_exit,
    declare_parameters,
    exit_on_help,
    init,
    robot_topic,
    run_node,
    wall_timer,
)

PROGRESS_EVERY = 10  # transitions between /trainer/progress messages (the world's flow control)
LOG_PROB_TOLERANCE = 1e-3  # nats between an agent's log-probability of its sample and the trainer's
JOIN_TIMEOUT = 10.0  # seconds the first weights wait for the world and every agent to be matched
SHAPES = "the learner's networks and topics are built from it at start"
PARAMETERS: dict[str, Param] = {
    "scenario": Param("navigation", "scenario the world serves: fixes the observation, action and task shapes",
                      OneOf(("navigation", "dynamic_targets")), fixed=SHAPES),
    # declared after `scenario`, whose robot count is its default (3 navigation, 4 dynamic_targets)
    "num_agents": Param(0, "number of robots N (default: the scenario's)", Range(1, 64), fixed=SHAPES),
    "algo": Param("madpg_tdec", "the algorithm (one whose actors agents run)", OneOf(ROS_TRAINABLE), fixed=SHAPES),
    "seed": Param(1, "seed of the networks, the replay sampler and the exploration schedule", Range(0),
                  fixed="the random streams are seeded once at start"),
    "episodes": Param(200, "planned episodes of the run: the exploration noise decays over it", Range(1),
                      fixed="the exploration schedule (and the checkpoint's run record) is fixed at start"),
    "weights_period": Param(1.0, "seconds between actor-weight publications", Range(0, above=True), runtime=True),
    "stats_period": Param(1.0, "seconds between TrainingStats messages; 0 stops them", Range(0), runtime=True),
    "checkpoint_dir": Param("", "directory of checkpoint.pt; empty: no checkpoints",
                            fixed="resuming reads it at start"),
    "checkpoint_period": Param(30.0, "seconds between checkpoints (one is always written at shutdown); 0: only "
                                     "at shutdown", Range(0), runtime=True),
    "resume": Param(True, "continue from checkpoint_dir/checkpoint.pt when it exists",
                    fixed="resuming happens at start"),
    "num_threads": Param(1, "torch threads of the updates: 1, since world and agents need the other cores "
                            "(more threads spin-wait against them)", Range(1, 64),
                         fixed="torch's thread pool is sized once at start"),
    "max_lag": Param(5000, "messages after which an incomplete step counts as missing (per fleet)", Range(1),
                     fixed="the assembler is built with it"),
    "fleets": Param([""], "namespaces of the fleets (world + agents) learned from, relative to the trainer's; "
                          "[''] is the one fleet in its own namespace", fixed=SHAPES),
    "share_timeout": Param(2.0, "on-policy learners: seconds a fleet may assemble no transition (since its "
                                "latest or its grant) before the update goes ahead without the rest of its share "
                                "(a stopped world, a missed step)",
                           Range(0, above=True), runtime=True),
}
HYPER = "the learner (networks, optimisers, replay) is built from it at start"


def check_fleets(fleets: list[str]) -> list[str]:
    """The fleet namespaces without trailing slashes; refuses repeats, and "" beside other fleets.

    A fleet in the trainer's own namespace would publish its counts on ``trainer/stats``, where
    several fleets' sums go.
    """
    names = [f.rstrip("/") if f.strip("/") else "" for f in fleets]
    if not names:
        raise ValueError("names no fleet (the default [''] is the trainer's own namespace)")
    if len(set(names)) != len(names):
        raise ValueError("names a fleet twice")
    if len(names) > 1 and "" in names:
        raise ValueError("mixes the trainer's own namespace ('') with other fleets; give every fleet a namespace")
    return names


@dataclasses.dataclass
class Fleet:
    """One fleet's share of the trainer: its assembler, its counts and its topics.

    ``name`` is relative to the trainer's namespace ("" is that namespace itself).
    """

    name: str
    assembler: TransitionAssembler
    last_returns: np.ndarray
    episode_returns: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)
    learned: int = 0  # this fleet's transitions processed (learned from or dropped), as trainer/progress reports
    off_policy: int = 0  # on-policy learners: this fleet's transitions dropped as not taken by the current policy
    segment: list[Transition] = dataclasses.field(default_factory=list)  # on-policy: this fleet's steps not yet learned
    progress_sent: int = 0
    episodes_seen: int = 0
    joined: bool = False
    published_version: int | None = None
    weight_pubs: dict[int, Publisher] = dataclasses.field(default_factory=dict)
    stats_pub: Publisher | None = None
    progress_pub: Publisher | None = None
    grant_pub: Publisher | None = None
    subs: list[Subscription] = dataclasses.field(default_factory=list)

    def topic(self, name: str) -> str:
        return f"{self.name}/{name}" if self.name else name

    @property
    def label(self) -> str:
        return fleet_label(self.name)


def fleet_label(name: str) -> str:
    return f"fleet {name}" if name else "the fleet"


class TrainerNode(ManagedNode):
    """Experience in, actor weights and statistics out.

    A managed node (``tdec_sim.ros.managed``): configure builds the learner (resumed from its
    checkpoint) and the publishers; activate subscribes the robots' topics and learns (so a world
    waiting for reward subscribers waits for an active trainer); deactivate unsubscribes and keeps
    the learner; cleanup and shutdown write the checkpoint first.
    """

    def __init__(self) -> None:
        super().__init__("trainer")
        scenario = declare_parameters(self, {"scenario": PARAMETERS["scenario"]})["scenario"]
        rest = {name: row for name, row in PARAMETERS.items() if name != "scenario"}
        p = {"scenario": scenario, **declare_parameters(
            self, rest, on_change=self._on_parameter,
            defaults={"num_agents": len(make_env(scenario).possible_agents)})}
        try:  # the scenario refuses what it does not take; say so before the node starts
            make_env(scenario, num_agents=p["num_agents"])
        except ValueError as err:
            raise StartupError(f"trainer: scenario {scenario} refuses these parameters: {err}") from None
        try:
            self.fleet_names = check_fleets(list(p["fleets"] or []))  # `fleets:=[]` comes as None
            for name in self.fleet_names:
                self.resolve_topic_name(f"{name}/{TRAINER_STATS}" if name else TRAINER_STATS)
        except (ValueError, RuntimeError) as err:
            raise StartupError(f"trainer: parameter fleets:={list(p['fleets'] or [])} is not allowed: {err}") from None
        torch.set_num_threads(p["num_threads"])
        self.algo: str = p["algo"]
        self.on_policy = algo_info(self.algo).on_policy
        self.version_offset = 0  # added to the update count: a resumed on-policy trainer's weights outrank the agents'
        self.scenario: str = p["scenario"]
        self.episodes_planned: int = max(int(p["episodes"]), 1)
        self.cfg = self._declare_algo_config(online_defaults(p["scenario"])[1], algo_info(self.algo).reads)
        # On-policy: each fleet's share of a rollout, granted to its world (see the module docstring).
        self.shares = RolloutShares(math.ceil(self.cfg.ppo_rollout_steps / len(self.fleet_names)), p["share_timeout"])
        self.params = p
        self.working: list = []  # subscriptions and the timer, while active
        self.guard = PublishGuard(RateLimitedLog(self))
        self.periods: dict[str, float] = {}
        self.fleets: list[Fleet] = []

    def configure(self) -> None:
        """The learner (resumed from checkpoint_dir when asked) and the publishers."""
        p = self.params
        env = make_env(p["scenario"], num_agents=p["num_agents"])
        self.spec = spec_from_env(env, seed=p["seed"])
        self.learner = make_algo(self.algo, self.spec, self.cfg, p["seed"])
        self.robot_ids = tuple(range(1, self.spec.num_agents + 1))
        self.action_space = env.action_space(self.spec.agents[0])
        self.fleets = [Fleet(name, TransitionAssembler(self.spec.num_agents, self.spec.obs_dim, self.spec.act_dim,
                                                       self.spec.num_tasks, max_lag=p["max_lag"],
                                                       on_reject=self._rejection_logger(name)),
                             last_returns=np.zeros(self.spec.num_tasks)) for name in self.fleet_names]
        self.checkpoint_dir = Path(p["checkpoint_dir"]) if p["checkpoint_dir"] else None
        self.train_cfg = TrainConfig(scenario=p["scenario"], algo=self.algo, episodes=self.episodes_planned,
                                     max_steps=self.spec.max_steps or 50, num_agents=p["num_agents"], seed=p["seed"])
        self.started = time.monotonic()
        self.episodes_seen = 0  # over every fleet: the exploration schedule's progress
        self.last_returns = np.zeros(self.spec.num_tasks)  # of the latest episode of any fleet
        if self.checkpoint_dir is not None and p["resume"] and (self.checkpoint_dir / CHECKPOINT_NAME).exists():
            self._resume()
        for fleet in self.fleets:
            fleet.weight_pubs = {rid: self.create_publisher(
                ActorWeights, fleet.topic(robot_topic(rid, "actor_weights")), WEIGHTS_QOS) for rid in self.robot_ids}
            fleet.stats_pub = self.create_publisher(TrainingStats, fleet.topic(TRAINER_STATS), STATS_QOS)
            fleet.progress_pub = self.create_publisher(UInt64, fleet.topic(TRAINER_PROGRESS), PROGRESS_QOS)
            if self.on_policy:  # an off-policy trainer never holds a world for an update
                fleet.grant_pub = self.create_publisher(UInt64, fleet.topic(TRAINER_GRANT), GRANT_QOS)
        # Several fleets: trainer/stats carries the sums (one fleet in the trainer's namespace publishes there itself).
        self.total_stats_pub = (None if self.fleet_names == [""]
                                else self.create_publisher(TrainingStats, TRAINER_STATS, STATS_QOS))
        # Periodic work runs from the learning path and from a timer, whichever comes first: under
        # a message backlog the executor may not get to timers for a long time.
        period = {name: self.get_parameter(f"{name}_period").value for name in ("weights", "stats", "checkpoint")}
        self.periods = {**period, "checkpoint": period["checkpoint"] if self.checkpoint_dir is not None else 0.0}
        fleets = "" if self.fleet_names == [""] else f", from fleets {', '.join(self.fleet_names)}"
        self.get_logger().info(
            f"trainer: {self.algo} on {p['scenario']} with {self.spec.num_agents} robots and "
            f"{self.learner.num_tasks} critic(s) per robot, utd {self.cfg.utd}{fleets}")

    def activate(self) -> None:
        """Subscribe every fleet's robot topics, send the current actors (to each fleet once joined), run the
        periodic work."""
        for fleet in self.fleets:
            fleet.subs = []
            for rid in self.robot_ids:
                fleet.subs += [
                    self.create_subscription(Observation, fleet.topic(robot_topic(rid, "observation")),
                                             lambda msg, f=fleet: self._on_observation(f, msg), TRAINER_QOS),
                    self.create_subscription(Action, fleet.topic(robot_topic(rid, "action")),
                                             lambda msg, f=fleet: self._on_action(f, msg), TRAINER_QOS),
                    self.create_subscription(RewardVector, fleet.topic(robot_topic(rid, "reward")),
                                             lambda msg, f=fleet: self._on_reward(f, msg), TRAINER_QOS)]
            self.working += fleet.subs
            fleet.joined = False
        self.last_done = dict.fromkeys(self.periods, time.monotonic())
        self.working.append(wall_timer(self, 0.1, self._periodic))
        self.activated = time.monotonic()
        self._join()

    def deactivate(self) -> None:
        """Unsubscribe and stop the periodic work; the learner and its replay stay."""
        for entity in self.working:
            if entity in set(self.timers):
                self.destroy_timer(entity)
            else:
                self.destroy_subscription(entity)
        self.working = []
        self.publish_stats()

    def cleanup(self) -> None:
        """Checkpoint (when checkpoint_dir is set), then drop the learner."""
        self.save()
        self.learner = None

    def _declare_algo_config(self, defaults: AlgoConfig, reads: frozenset[str]) -> AlgoConfig:
        """Every hyper-parameter the algorithm reads is a ROS parameter, defaulting to the paper's table
        (but for ``ONLINE_OVERRIDES``, made for runs of minutes).

        A given value for a hyper-parameter it does not read is refused rather than silently ignored.
        """
        given = set(self._parameter_overrides) & {f.name for f in dataclasses.fields(AlgoConfig)}
        try:
            check_reads(self.algo, given)
        except ValueError as err:
            raise StartupError(f"trainer: {err}") from None
        docs = field_docs(AlgoConfig)
        defaults_by_name = {name: getattr(defaults, name) for name in sorted(reads)}
        table = {name: Param(list(d) if isinstance(d, tuple) else d, docs.get(name, ""), fixed=HYPER)
                 for name, d in defaults_by_name.items()}
        values = declare_parameters(self, table)
        return dataclasses.replace(defaults, **{
            name: tuple(values[name]) if isinstance(d, tuple) else type(d)(values[name])
            for name, d in defaults_by_name.items()})

    def _on_parameter(self, name: str, value: object) -> None:
        """Apply a runtime parameter change (already validated against PARAMETERS)."""
        if name == "share_timeout":
            self.shares.timeout = float(value)
        kind = name.removesuffix("_period")
        if kind in self.periods and (kind != "checkpoint" or self.checkpoint_dir is not None):
            self.periods[kind] = float(value)

    # -- experience ---------------------------------------------------------------------------

    def _rejection_logger(self, fleet: str) -> Callable[[str, str], None]:
        """Each kind of misaligned message logged (rate-limited per kind), so the count comes with its cause."""
        label = fleet_label(fleet)

        def log(reason: str, what: str) -> None:
            self.guard.log.warn(f"misaligned {fleet} {reason}", f"{label}: ignored the {what}: {reason}", period=10.0)
        return log

    def _on_observation(self, fleet: Fleet, msg: Observation) -> None:
        self._learn(fleet, fleet.assembler.add_observation(msg.robot_id, msg.episode, msg.step, as_numpy(msg.data)))

    def _on_action(self, fleet: Fleet, msg: Action) -> None:
        sent = as_numpy(msg.data)
        action, _ = applied_action(sent, self.action_space)
        if action is None:  # the world refused it too; the robot's valid action may follow
            fleet.assembler.reject("refused by the action space", "act", msg.robot_id, msg.episode, msg.step)
            return
        # On-policy learners learn from the Gaussian sample itself (its log-probability is of it); the world clips it.
        taken = sent.astype(np.float32) if self.on_policy else action
        self._learn(fleet, fleet.assembler.add_action(msg.robot_id, msg.episode, msg.step, taken,
                                                      msg.policy_version, msg.log_prob))

    def _on_reward(self, fleet: Fleet, msg: RewardVector) -> None:
        rewards = as_numpy(msg.rewards, np.float64)
        if rewards.shape == (self.spec.num_tasks,):
            sums = fleet.episode_returns.setdefault(msg.episode, np.zeros(self.spec.num_tasks))
            sums += rewards
        self._learn(fleet, fleet.assembler.add_reward(msg.robot_id, msg.episode, msg.step, rewards, msg.done,
                                                      msg.terminated, msg.action_missing))

    @property
    def weights_version(self) -> int:
        """The version of the learner's current actors, as published."""
        return self.learner.updates + self.version_offset

    def _outrank_newer_weights(self, t: Transition) -> None:
        """Agents acting with weights newer than ours: we resumed from an older checkpoint; number ours past theirs."""
        newest, version = int(t.policy_versions.max()), self.weights_version
        if newest > version:
            self.version_offset += newest - version + 1
            self.get_logger().warning(
                f"the agents act with weights v{newest}, newer than this trainer's v{version} (resumed from an older "
                f"checkpoint?): its weights are v{self.weights_version} from now on")
            self.publish_weights()

    def _off_policy(self, t: Transition) -> tuple[str, bool]:
        """Why ``t`` was not taken by the current policy ('' if it was), and whether that is unexpected (an older
        version after an update is not)."""
        version = self.weights_version
        for rid, v, log_prob in zip(self.robot_ids, t.policy_versions, t.log_probs, strict=True):
            if v == ZERO_FILLED:
                return f"robot {rid}'s action was zero-filled by the world", True
            if v != version:
                return f"robot {rid} acted with weights v{v}, the policy is v{version}", False
            if not np.isfinite(log_prob):
                return f"robot {rid} sent no log-probability (is it acting greedily, explore:=false?)", True
        gap = np.abs(self.learner.log_prob(t.obs, t.act) - t.log_probs)
        if gap.max() > LOG_PROB_TOLERANCE:
            rid = self.robot_ids[int(gap.argmax())]
            return f"robot {rid}'s log-probability is {gap.max():.3g} from the policy's (not its sample?)", True
        return "", False

    def _store(self, t: Transition) -> None:
        """Hand one transition to the learner and let it update (a truncation bootstraps, see cut_transition)."""
        next_act, terminated = t.next_act, np.full(len(self.robot_ids), t.terminated, np.float32)
        if next_act is None:  # truncated: no a_{t+1} will be taken
            next_act, terminated = self.learner.cut_transition(t.next_obs, terminated)
        self.learner.add_transition(t.obs, t.act, t.reward, t.next_obs, next_act, terminated)
        if self.on_policy:
            self.learner.collect()  # the update waits for every fleet's share: _update_when_shares_are_in
        else:
            self.learner.train_step()

    def _take_on_policy(self, fleet: Fleet, t: Transition) -> None:
        """Collect the fleet's on-policy steps into a segment; an episode's end or a dropped step closes it.

        GAE runs over the rollout in storage order, so one fleet's steps must be stored together: fleets'
        segments are stored one after another, never interleaved, each ending in a cut.
        """
        self._outrank_newer_weights(t)
        why, unexpected = self._off_policy(t)
        if why:
            fleet.off_policy += 1
            if unexpected:
                self.guard.log.warn("off_policy", f"{fleet.label}: dropped episode {t.episode} step {t.step}: {why}",
                                    period=10.0)
            self._flush(fleet, gap=True)
            return
        fleet.segment.append(t)
        if t.done:
            self._flush(fleet, gap=False)

    def _flush(self, fleet: Fleet, gap: bool) -> None:
        """Store the fleet's segment while it is still the current policy's (updates flush every segment first)."""
        segment, fleet.segment = fleet.segment, []
        for k, t in enumerate(segment):
            if (t.policy_versions != self.weights_version).any() or self.learner.store_full():
                # Stale (an update came between) or no room (a resumed partial rollout plus the new shares; the
                # update follows at once): never learned from.
                fleet.off_policy += len(segment) - k
                why = "the rollout store is full" if self.learner.store_full() else "stale"
                self.guard.log.warn("unstored", f"{fleet.label}: dropped {len(segment) - k} steps: {why}", period=10.0)
                segment = segment[:k]
                break
            self._store(t)
        if gap and segment:
            self.learner.break_rollout()  # the segment stops short of its episode's end: no GAE past it

    def _grant(self, fleet: Fleet) -> None:
        """Let the fleet's world take its share of the next rollout (and tell it all it has learned from, so
        its max_trainer_lag does not hold it instead)."""
        steps = self.shares.grant(fleet.name, time.monotonic())
        self.guard.publish(fleet.progress_pub, UInt64(data=fleet.learned))
        fleet.progress_sent = fleet.learned
        self.guard.publish(fleet.grant_pub, UInt64(data=steps))

    def _update_when_shares_are_in(self) -> None:
        """Update when ``RolloutShares.decide`` says so (every joined fleet's share is in, or a pending one has been
        silent for share_timeout seconds, or the store is full); then the new weights, then the next shares. With
        nothing collected there is no update, but the silent fleets are granted again (a world that took its share
        without the trainer seeing it would otherwise hold for ever)."""
        joined = [fleet for fleet in self.fleets if fleet.joined]
        if not joined:
            return
        now = time.monotonic()
        full = self.learner.store_full()
        collected = bool(len(self.learner.buffer) or any(fleet.segment for fleet in self.fleets))
        decision = self.shares.decide([fleet.name for fleet in joined], now, full, collected)
        pending = [fleet for fleet in joined if fleet.name in decision.pending]
        if decision.verdict is Verdict.WAIT:
            return
        if decision.verdict is Verdict.REGRANT:
            for fleet in pending:
                self._grant(fleet)
            return
        for fleet in pending:
            share = self.shares.of(fleet.name)
            why = "the rollout store is full" if full else f"nothing from it for {now - share.last_heard:.1f} s"
            self.guard.log.warn(f"share {fleet.name}", f"{fleet.label}: updating without the last "
                                                       f"{share.left} steps of its share: {why}", period=10.0)
        for fleet in self.fleets:
            self._flush(fleet, gap=True)
        if len(self.learner.buffer):
            self.learner.update_rollout()
            self.publish_weights()  # before the grants, so the agents have them when the worlds step again
        for fleet in joined:
            self._grant(fleet)

    def _learn(self, fleet: Fleet, transitions: list[Transition]) -> None:
        if transitions:
            self.shares.heard(fleet.name, time.monotonic())
        for t in transitions:
            if self.on_policy:
                self._take_on_policy(fleet, t)
                # The share is the steps the current policy takes: a step of the share before (in flight during
                # the update) is dropped and not counted, so the counts realign at every share.
                self.shares.took(fleet.name, by_current_policy=not (
                    (t.policy_versions >= 0) & (t.policy_versions < self.weights_version)).any())
            else:
                self._store(t)
            fleet.learned += 1
            if t.done or fleet.learned - fleet.progress_sent >= PROGRESS_EVERY:
                self.guard.publish(fleet.progress_pub, UInt64(data=fleet.learned))
                fleet.progress_sent = fleet.learned
            if t.done:
                fleet.episodes_seen += 1
                self.episodes_seen += 1
                self.learner.set_progress(self.episodes_seen / self.episodes_planned)
                fleet.last_returns = fleet.episode_returns.pop(t.episode, fleet.last_returns)
                self.last_returns = fleet.last_returns
                for old in [e for e in fleet.episode_returns if e < t.episode]:
                    del fleet.episode_returns[old]
        if self.on_policy and transitions and fleet.joined and self.shares.share_done(fleet.name):
            # A step's transition needs the next step (a_{t+1}, s_{t+1}), so the share's last one, unless it ends
            # the episode, comes only once the world steps again: after the update, stale, dropped.
            self.shares.close(fleet.name)
            self._flush(fleet, gap=True)
            self._update_when_shares_are_in()
        elif self.on_policy and self.learner.store_full():
            self._update_when_shares_are_in()
        if transitions:
            self._periodic()

    def _join(self) -> None:
        """Publish a fleet's first weights once its experience topics have their publishers and its world hears
        our progress.

        Agents act only once they have weights, so the world's steps wait for this: a trainer
        started after the world and the agents misses at most the first step (published before it
        subscribed), instead of the steps during which its subscriptions matched one by one. After
        JOIN_TIMEOUT seconds it publishes anyway (an agent, a fleet may never come), and says what is
        missing; the weights are latched, so a fleet that comes later gets them at once.
        """
        waited = time.monotonic() - self.activated
        joining = []
        for fleet in self.fleets:
            if fleet.joined:
                continue
            unmatched = [sub.topic_name for sub in fleet.subs if sub.get_publisher_count() < 1]
            if fleet.progress_pub.get_subscription_count() < 1:
                unmatched.append(f"{fleet.progress_pub.topic_name} (the world's flow control)")
            if unmatched and waited < JOIN_TIMEOUT:
                continue
            if unmatched:
                self.get_logger().warning(f"publishing weights to {fleet.label} after {waited:.0f} s without a peer "
                                          f"on: {', '.join(unmatched)}")
            fleet.joined = True
            # The world's flow control counts from this first report: the steps it took before, while our
            # subscriptions were matching, never reached us and must not hold it.
            self.guard.publish(fleet.progress_pub, UInt64(data=fleet.learned))
            joining.append(fleet)
        self.publish_weights()
        if self.on_policy:
            for fleet in joining:
                self._grant(fleet)

    def _periodic(self) -> None:
        """Weights, statistics and checkpoints, each when its period has passed (once a fleet has joined)."""
        if not all(fleet.joined for fleet in self.fleets):
            self._join()
        if not any(fleet.joined for fleet in self.fleets):
            return
        if self.on_policy:
            self._update_when_shares_are_in()  # a fleet gone quiet (the timer's call) must not stall the rest
        now = time.monotonic()
        for kind, action in (("weights", self.publish_weights), ("stats", self.publish_stats),
                             ("checkpoint", self.save)):
            if self.periods[kind] > 0 and now - self.last_done[kind] >= self.periods[kind]:
                self.last_done[kind] = now
                action()

    # -- outputs ------------------------------------------------------------------------------

    def publish_weights(self) -> None:
        """Send every joined fleet's agents their actors, when they changed since that fleet's last publication."""
        version = self.weights_version
        due = [fleet for fleet in self.fleets if fleet.joined and fleet.published_version != version]
        if not due:
            return
        sigma = 0.0 if self.on_policy else float(self.learner.sigma)
        std = self.learner.std if self.on_policy else None
        stamp = self.get_clock().now().to_msg()
        for rid, state in zip(self.robot_ids, self.learner.export_actors(), strict=True):
            msg = pack_actor(state, rid, version, self.algo, sigma, std)
            msg.header.stamp = stamp
            for fleet in due:
                self.guard.publish(fleet.weight_pubs[rid], msg)
        for fleet in due:
            fleet.published_version = version

    def publish_stats(self) -> None:
        """Each fleet's counts on its ``<fleet>/trainer/stats``; with several fleets, the sums on ``trainer/stats``."""
        for fleet in self.fleets:
            a = fleet.assembler
            self.guard.publish(fleet.stats_pub, self._stats(a.emitted, a.missing, a.skipped, a.misaligned,
                                                            fleet.off_policy, self.shares.of(fleet.name).short_updates,
                                                            fleet.last_returns, fleet.published_version or 0))
        if self.total_stats_pub is not None:
            self.guard.publish(self.total_stats_pub, self._stats(
                *(sum(getattr(f.assembler, name) for f in self.fleets)
                  for name in ("emitted", "missing", "skipped", "misaligned")),
                sum(f.off_policy for f in self.fleets),
                sum(share.short_updates for share in self.shares.fleets.values()),
                self.last_returns, max(f.published_version or 0 for f in self.fleets)))

    def _stats(self, transitions: int, missing: int, skipped: int, misaligned: int, off_policy: int,
               short_updates: int, returns: np.ndarray, weights_version: int) -> TrainingStats:
        msg = TrainingStats(algo=self.algo, updates=self.learner.updates, transitions=transitions,
                            buffer_size=len(self.learner.buffer), missing_transitions=missing,
                            skipped_at_join=skipped, misaligned_messages=misaligned, weights_version=weights_version,
                            off_policy_dropped=off_policy, short_updates=short_updates)
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.update_to_data = self.learner.updates / max(self.learner.env_steps, 1)
        if self.learner.updates:
            losses = self.learner.loss_breakdown()
            msg.critic_losses = [float(v) for v in losses["critic_losses"]]
            msg.actor_loss = float(sum(losses["actor_losses"]) / len(losses["actor_losses"]))
        msg.task_returns = [float(v) for v in returns]
        msg.task_names = list(self.spec.task_names)
        msg.publish_failure_topics, msg.publish_failures = self.guard.fields()
        return msg

    def save(self) -> None:
        """The checkpoint format of `tdec train`, so `tdec eval`, agents and a restarted trainer read it."""
        if self.checkpoint_dir is None:
            return
        save_learner(self.checkpoint_dir, self.train_cfg, self.cfg, self.spec, self.learner, self.episodes_seen,
                     time.monotonic() - self.started, with_replay=True)

    def finish(self) -> None:
        """Report once the node stops (Ctrl-C, SIGTERM: the shutdown transition, whose cleanup checkpoints)."""
        def counts(fleet: Fleet) -> str:
            a = fleet.assembler
            short = self.shares.of(fleet.name).short_updates
            dropped = (f", {fleet.off_policy} not taken by the current policy (dropped), {short} "
                       f"updates without the rest of its share" if self.on_policy else "")
            why = ", ".join(f"{n} {reason}" for reason, n in a.rejected.most_common())
            why = f" ({why})" if why else ""
            return (f"{a.emitted} transitions, {a.missing} missing, {a.misaligned} misaligned{why}, "
                    f"{a.skipped} skipped before its first complete transition{dropped}")

        if self.fleet_names == [""]:
            self.get_logger().info(f"stopped after {self.learner.updates} updates, {counts(self.fleets[0])}")
            return
        self.get_logger().info(f"stopped after {self.learner.updates} updates on "
                               f"{sum(f.assembler.emitted for f in self.fleets)} transitions of "
                               f"{len(self.fleets)} fleets")
        for fleet in self.fleets:
            self.get_logger().info(f"  {fleet.label}: {counts(fleet)}, {fleet.episodes_seen} episodes, "
                                   f"weights v{fleet.published_version or 0}")

    def _resume(self) -> None:
        ckpt = load_checkpoint(self.checkpoint_dir)
        with_replay = restore_learner(self.learner, ckpt, self.checkpoint_dir)
        self.episodes_seen = int(ckpt["progress"]["episode"])
        self.get_logger().info(
            f"resumed from {self.checkpoint_dir}: {self.learner.updates} updates, {len(self.learner.buffer)} "
            f"transitions in replay{'' if with_replay else ' (no matching replay.pt)'}, {self.episodes_seen} episodes")


def main(args: list[str] | None = None) -> None:
    exit_on_help(args, __doc__, PARAMETERS)
    init(args)
    node = create_node_or_exit(TrainerNode)
    node.start()  # autostart: configure and activate, as `ros2 run` always did
    run_node(node, until=lambda: node.finalized, before_exit=node.stop)  # shutdown: checkpoint


if __name__ == "__main__":
    main()
