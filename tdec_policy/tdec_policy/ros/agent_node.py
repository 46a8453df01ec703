"""The `agent` node: one robot's actor, MADPG-TDec's or MAPPO-TDec's (`ros2 run tdec_policy agent --id 1`).

Inference only. It answers each observation of its robot with exactly one action carrying the
observation's (episode, step) -- in lockstep that is the one action per step the world waits
for, in realtime one per new observation. The policy comes from the trainer's latched weights
topic (so a late or restarted agent is current at once) or, for deployment without a trainer,
from a checkpoint file. Until a policy exists the newest observation is held and answered as
soon as one arrives. The first action also waits until the action writer has matched every reader
the graph lists on its topic, the world's among them (and ``min_action_subscribers``, if set), since a
reliable volatile writer gives a reader it matches late nothing of what came before: the world, whose
reader saw this writer first, would otherwise wait ``first_action_timeout`` and zero-fill step 0.

Exploring, it adds the trainer's noise: weights of an off-policy learner (madpg_tdec) come with an
``exploration_sigma`` and the agent sends ``clip(mean + sigma * N(0, 1))``; weights of an on-policy
learner (mappo_tdec) come with the policy's ``action_std``, and the agent sends the unclipped sample
``mean + action_std * N(0, 1)`` with its log-probability and the weights' version, which is what
the trainer checks to learn only from its current policy (the world clips the sample).

It also listens to its peers' actions: agent i's sub-critics are defined on (s_i, a_i, a_-i),
and the periodic status line reports which step each peer last acted on, which is the first
thing to look at when a lockstep world stalls. Transitions are assembled by the trainer, which
sees every robot's topics (see the README for why).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from tdec_msgs.msg import Action, ActorWeights, Observation
from tdec_policy.core.nets import Actor, load_actor
from tdec_policy.ros.weights_msg import WeightsRejected, action_std_of, unpack_actor
from tdec_sim.ros.plumbing import (
    TRAINING_QOS,
    WEIGHTS_QOS,
    Param,
    ParameterError,
    PublishGuard,
    Range,
    RateLimitedLog,
    StartupError,
    as_numpy,
    create_node_or_exit,
    declare_parameters,
    exit_on_help,
    fleet_namespace,
    init,
    peer_topic,
    robot_node_args,
    run_node,
    to_field,
    wall_timer,
)

BUILT = "the node's subscriptions are built from it at start"
PARAMETERS: dict[str, Param] = {
    "num_agents": Param(3, "robots in the team; the agent follows the actions of robots 1..N but itself", Range(1, 64),
                        fixed=BUILT),
    "checkpoint": Param("", "tdec checkpoint (file or run directory) to act from; empty: wait for the trainer",
                        fixed="the policy is loaded once at start (a trainer's weights replace it live)"),
    "explore": Param(True, "add the Gaussian exploration noise the trainer sends with its weights (madpg: a sigma "
                           "that decays over the run; mappo: the policy's std, sampled unclipped with its "
                           "log-probability); a checkpoint's actor comes with none and acts greedily; "
                           "false: always greedy", runtime=True),
    "seed": Param(0, "seed of the exploration noise (offset by robot_id)", Range(0),
                  fixed="the noise generator is seeded once at start"),
    "min_action_subscribers": Param(0, "before the first action, wait until the action topic has this many matched "
                                       "subscribers (world, trainer, recorder, peers), so none misses step 0", Range(0),
                                    fixed="it only matters before the first action"),
    "follow_peers": Param(True, "subscribe the peers' actions to report their progress in the status line",
                          fixed=BUILT),
    "status_period": Param(10.0, "seconds of wall time between status log lines; 0 disables them", Range(0),
                           runtime=True),
}
SERVED_CHECK_AFTER = 3.0  # seconds without a world serving this robot before the agent says so
# Seconds the first action waits at most for a listed reader the writer cannot match (it asks for other QoS) or for
# an observation publisher that reads no actions (a bag player).
UNMATCHED_READER_WAIT = 5.0


class AgentNode(Node):
    """Observation in, action out; weights from the trainer or a checkpoint."""

    def __init__(self, robot_id: int) -> None:
        super().__init__("agent", namespace=f"/robot{robot_id}")
        given = self._parameter_overrides.get("robot_id")
        if given is not None and given.value != robot_id:
            raise ParameterError("agent", "robot_id", given.value,
                                 "the robot is chosen with --id N, which also picks the /robot<N> namespace")
        self.declare_parameter("robot_id", robot_id, ParameterDescriptor(
            description="this robot's id, set by --id (read-only: the node lives in <namespace>/robot<id>)",
            read_only=True),
            ignore_override=True)
        self.robot_id = robot_id
        p = declare_parameters(self, PARAMETERS, on_change=self._on_parameter)
        self.explore: bool = p["explore"]
        self.rng = np.random.default_rng(p["seed"] + 1000 * self.robot_id)
        self.actor: Actor | None = None
        self.version: int | None = None
        self.sigma = 0.0
        self.action_std: np.ndarray | None = None  # an on-policy learner's Gaussian std, with its weights
        self.held: Observation | None = None
        self.answered: tuple[int, int] | None = None
        self.counts = {"actions": 0, "weights_accepted": 0, "weights_rejected": 0, "terminal_observations": 0}
        self.peer_steps: dict[int, tuple[int, int]] = {}
        self.log = RateLimitedLog(self)
        self.guard = PublishGuard(self.log)

        checkpoint = p["checkpoint"]
        if checkpoint:
            try:
                self.actor = load_actor(checkpoint, self.robot_id)
            except (OSError, ValueError, KeyError, IndexError) as err:
                raise StartupError(f"agent: parameter checkpoint:={checkpoint!r} gives no actor for robot "
                                   f"{self.robot_id}: {err}") from None
            self.version = 0
            self.get_logger().info(f"acting from checkpoint {checkpoint}")
        self.action_pub = self.create_publisher(Action, "action", TRAINING_QOS)
        self.obs_sub = self.create_subscription(Observation, "observation", self._on_observation, TRAINING_QOS)
        self.create_subscription(ActorWeights, "actor_weights", self._on_weights, WEIGHTS_QOS)
        for peer in range(1, p["num_agents"] + 1):
            if p["follow_peers"] and peer != self.robot_id:
                self.create_subscription(Action, peer_topic(self.get_namespace(), self.robot_id, peer, "action"),
                                         lambda msg, peer=peer: self._on_peer_action(peer, msg), TRAINING_QOS)
        self.status_timer = None
        self._on_parameter("status_period", p["status_period"])
        self.min_action_subscribers: int = p["min_action_subscribers"]
        self.observers_ready = False
        self.observers_since: float | None = None  # when the first action began to wait for its readers
        self.said_holding = False  # the first action's wait for its readers was logged
        self.observers_timer = wall_timer(self, 0.02, self._release_held)
        self.started = time.monotonic()
        self.served_timer = wall_timer(self, 1.0, self._check_served)

    def _on_parameter(self, name: str, value: object) -> None:
        """Apply a runtime parameter change (already validated against PARAMETERS)."""
        if name == "explore":
            self.explore = bool(value)
        elif name == "status_period":
            if self.status_timer is not None:
                self.destroy_timer(self.status_timer)
            self.status_timer = wall_timer(self, float(value), self._log_status) if value > 0 else None

    def _check_served(self) -> None:
        """Say so, within a few seconds, when the graph has a world that does not serve this robot."""
        if self.obs_sub.get_publisher_count() > 0:
            self.destroy_timer(self.served_timer)
            return
        if time.monotonic() - self.started < SERVED_CHECK_AFTER:
            return
        fleet = fleet_namespace(self.get_namespace(), self.robot_id)
        served = sorted(int(m.group(1)) for name, _ in self.get_topic_names_and_types()
                        if (m := re.fullmatch(rf"{re.escape(fleet)}/robot(\d+)/observation", name))
                        and self.count_publishers(name) > 0)
        if served:
            self.log.warn("served", f"no world serves robot {self.robot_id}: the world on this graph serves robots "
                                    f"{served[0]}..{served[-1]} (start this agent with --id in that range, or the "
                                    f"world with more robots)", period=10.0)
        else:
            self.log.warn("served", f"waiting for a world that serves robot {self.robot_id} "
                                    f"(no observation publisher yet)", period=30.0)

    def _on_observation(self, obs: Observation) -> None:
        if obs.done:  # the episode's last observation: nothing to act on
            self.counts["terminal_observations"] += 1
            return
        if self.answered is not None and (obs.episode, obs.step) <= self.answered:
            return  # already answered: exactly one action per step
        if self.actor is None or not self._observers_matched():
            self.held = obs
            return
        self._act(obs)

    def _observers_matched(self) -> bool:
        """Whether the first action can go: the writer has matched the world's reader and every other reader the
        graph lists on the action topic (at most UNMATCHED_READER_WAIT seconds), and at least min_action_subscribers
        (without limit). Checked until it first holds."""
        if self.observers_ready:
            return True
        topic = self.action_pub.topic_name
        listed = self.get_subscriptions_info_by_topic(topic)
        readers = {(info.node_namespace, info.node_name) for info in listed}
        worlds = {(info.node_namespace, info.node_name)
                  for info in self.get_publishers_info_by_topic(self.obs_sub.topic_name)}
        matched = self.action_pub.get_subscription_count()
        now = time.monotonic()
        self.observers_since = self.observers_since or now
        if matched < self.min_action_subscribers:
            if self.held is not None:
                self.log.warn("held", f"holding step {self.held.step}: the action topic has {matched} of "
                                      f"{self.min_action_subscribers} required subscribers")
            return False
        if not (worlds <= readers and matched >= len(listed)):
            if now - self.observers_since < UNMATCHED_READER_WAIT:
                if self.held is not None and not self.said_holding:
                    self.said_holding = True
                    self.get_logger().info(f"holding step {self.held.step}: the action writer has matched {matched} "
                                           f"of the {len(listed)} readers the graph lists (the world's "
                                           f"{'among them' if worlds <= readers else 'not yet'}); it acts once "
                                           "they are matched")
                return False
            no_world = "" if worlds <= readers else "; the observation's publisher reads no actions"
            self.log.warn("unmatched", f"acting after {UNMATCHED_READER_WAIT:.0f} s with {matched} of the "
                                       f"{len(listed)} readers the graph lists on {topic} matched{no_world}: a "
                                       f"reader asking for QoS this writer does not offer "
                                       f"({TRAINING_QOS.reliability.name.lower()}, "
                                       f"{TRAINING_QOS.durability.name.lower()}) gets nothing")
        self.observers_ready = True
        self.observers_timer.cancel()
        return True

    def _release_held(self) -> None:
        """Answer the held observation once a policy exists and the action's observers are matched."""
        if self.held is not None and self.actor is not None and self._observers_matched():
            held, self.held = self.held, None
            self._on_observation(held)

    def _act(self, obs: Observation) -> None:
        x = as_numpy(obs.data)
        if x.shape != (self.actor.obs_dim,):
            self.log.warn("observation", f"observation has {x.size} values, the policy expects "
                                         f"{self.actor.obs_dim}; not acting")
            return
        action, log_prob = self._choose(np.asarray(self.actor.act(x), np.float32))
        msg = Action(robot_id=self.robot_id, episode=obs.episode, step=obs.step,
                     policy_version=self.version or 0, log_prob=log_prob)
        msg.header.stamp = obs.header.stamp
        msg.header.frame_id = f"robot{self.robot_id}/base_link"
        msg.data = to_field(action)
        self.guard.publish(self.action_pub, msg)
        self.answered = (obs.episode, obs.step)
        self.counts["actions"] += 1

    def _choose(self, mean: np.ndarray) -> tuple[np.ndarray, float]:
        """The action to send for the policy's ``mean``, and its log-probability (NaN unless a Gaussian sample)."""
        if not self.explore:
            return mean, math.nan
        if self.action_std is not None:  # on-policy: the policy's own sample, unclipped, and its density
            noise = self.rng.standard_normal(mean.shape)
            log_prob = float(np.sum(-0.5 * noise**2 - np.log(self.action_std.astype(np.float64))
                                    - 0.5 * math.log(2.0 * math.pi)))
            return (mean + self.action_std * noise).astype(np.float32), log_prob
        if self.sigma > 0:
            return np.clip(mean + self.rng.normal(0.0, self.sigma, mean.shape), -1.0, 1.0).astype(np.float32), math.nan
        return mean, math.nan

    def _on_weights(self, msg: ActorWeights) -> None:
        try:
            actor = unpack_actor(msg, self.robot_id, self.version, self.actor)
        except WeightsRejected as why:
            self.counts["weights_rejected"] += 1
            self.log.warn("weights", f"refused actor weights version {msg.version}: {why}; "
                                     f"keeping version {self.version}")
            return
        self.actor, self.version, self.sigma = actor, msg.version, float(msg.exploration_sigma)
        self.action_std = action_std_of(msg)
        self.counts["weights_accepted"] += 1
        self._release_held()

    def _on_peer_action(self, peer: int, msg: Action) -> None:
        self.peer_steps[peer] = (msg.episode, msg.step)

    def _log_status(self) -> None:
        peers = ", ".join(f"{p}: ep {e} step {s}" for p, (e, s) in sorted(self.peer_steps.items())) or "none yet"
        policy = "no policy yet" if self.version is None else f"policy v{self.version}"
        self.get_logger().info(f"{policy}, {self.counts}, peers last acted: {peers}")


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse would print the usage first)
        self.exit(2, f"{self.prog}: {message} (usage: agent --id N [--ros-args ...])\n")


def parse_robot_id(argv: list[str]) -> int:
    """The `--id N` of `ros2 run tdec_policy agent --id N` (ROS arguments are left to rclpy); required."""
    parser = _OneLineParser(prog="agent", description="one robot's policy node")
    parser.add_argument("--id", type=int, dest="robot_id", help="robot id 1..N (namespace /robot<id>)")
    known, _ = parser.parse_known_args(remove_ros_args(argv)[1:])
    if known.robot_id is None:
        parser.error("--id N is required: the robot this agent drives (1..N); it also picks the /robot<N> namespace")
    if known.robot_id < 1:
        parser.error(f"--id must be 1 or more, not {known.robot_id}")
    return known.robot_id


def main(args: list[str] | None = None) -> None:
    argv = sys.argv if args is None else args
    exit_on_help(argv, __doc__, PARAMETERS)
    robot_id = parse_robot_id(argv)
    init(robot_node_args(argv, robot_id))  # `-r __ns:=/fleet1` puts it in /fleet1/robot<id>
    run_node(create_node_or_exit(lambda: AgentNode(robot_id)))


if __name__ == "__main__":
    main()
