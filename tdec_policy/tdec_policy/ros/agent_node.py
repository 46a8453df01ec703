"""The `agent` node: one robot's MADPG-TDec actor (`ros2 run tdec_policy agent --id 1`).

Inference only. It answers each observation of its robot with exactly one action carrying the
observation's (episode, step) -- in lockstep that is the one action per step the world waits
for, in realtime one per new observation. The policy comes from the trainer's latched weights
topic (so a late or restarted agent is current at once) or, for deployment without a trainer,
from a checkpoint file. Until a policy exists the newest observation is held and answered as
soon as one arrives; with ``min_action_subscribers`` the first action also waits until that many
subscribers (world, trainer, recorder, peers) are matched, since a reliable volatile topic gives a
late subscriber nothing of what came before.

It also listens to its peers' actions: agent i's sub-critics are defined on (s_i, a_i, a_-i),
and the periodic status line reports which step each peer last acted on, which is the first
thing to look at when a lockstep world stalls. Transitions are assembled by the trainer, which
sees every robot's topics (see the README for why).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args

from tdec_msgs.msg import Action, ActorWeights, Observation
from tdec_policy.core.nets import Actor, load_actor
from tdec_policy.ros.weights_msg import WeightsRejected, unpack_actor
from tdec_sim.ros.plumbing import (
    TRAINING_QOS,
    WEIGHTS_QOS,
    RateLimitedLog,
    as_numpy,
    declare_parameters,
    init,
    peer_topic,
    robot_node_args,
    run_node,
    to_field,
    wall_timer,
)

PARAMETERS: dict[str, tuple[object, str]] = {
    "robot_id": (1, "this robot's id, 1..N (`--id N` sets it); the node lives in <namespace>/robot<id>"),
    "num_agents": (3, "robots in the team; the agent follows the actions of robots 1..N but itself"),
    "checkpoint": ("", "tdec checkpoint (file or run directory) to act from; empty: wait for the trainer"),
    "explore": (False, "add Gaussian exploration noise with the sigma the trainer sends (training runs)"),
    "seed": (0, "seed of the exploration noise (offset by robot_id)"),
    "min_action_subscribers": (0, "before the first action, wait until the action topic has this many matched "
                                  "subscribers (world, trainer, recorder, peers), so none misses step 0"),
    "follow_peers": (True, "subscribe the peers' actions to report their progress in the status line"),
    "status_period": (10.0, "seconds between status log lines; 0 disables them"),
}


class AgentNode(Node):
    """Observation in, action out; weights from the trainer or a checkpoint."""

    def __init__(self, robot_id: int | None = None) -> None:
        overrides = [] if robot_id is None else [Parameter("robot_id", value=robot_id)]
        rid = robot_id if robot_id is not None else 1
        super().__init__("agent", namespace=f"/robot{rid}", parameter_overrides=overrides)
        declare_parameters(self, PARAMETERS)
        self.robot_id: int = self.get_parameter("robot_id").value
        if robot_id is None and self.robot_id != rid:
            raise ValueError("set the robot with `--id N` (it also picks the /robot<N> namespace)")
        self.explore: bool = self.get_parameter("explore").value
        self.rng = np.random.default_rng(self.get_parameter("seed").value + 1000 * self.robot_id)
        self.actor: Actor | None = None
        self.version: int | None = None
        self.sigma = 0.0
        self.held: Observation | None = None
        self.answered: tuple[int, int] | None = None
        self.counts = {"actions": 0, "weights_accepted": 0, "weights_rejected": 0, "terminal_observations": 0}
        self.peer_steps: dict[int, tuple[int, int]] = {}
        self.log = RateLimitedLog(self)

        checkpoint = self.get_parameter("checkpoint").value
        if checkpoint:
            self.actor = load_actor(checkpoint, self.robot_id)
            self.version = 0
            self.get_logger().info(f"acting from checkpoint {checkpoint}")
        self.action_pub = self.create_publisher(Action, "action", TRAINING_QOS)
        self.create_subscription(Observation, "observation", self._on_observation, TRAINING_QOS)
        self.create_subscription(ActorWeights, "actor_weights", self._on_weights, WEIGHTS_QOS)
        follow = self.get_parameter("follow_peers").value
        for peer in range(1, self.get_parameter("num_agents").value + 1):
            if follow and peer != self.robot_id:
                self.create_subscription(Action, peer_topic(self.get_namespace(), self.robot_id, peer, "action"),
                                         lambda msg, peer=peer: self._on_peer_action(peer, msg), TRAINING_QOS)
        period = self.get_parameter("status_period").value
        if period > 0:
            wall_timer(self, period, self._log_status)
        self.min_action_subscribers: int = self.get_parameter("min_action_subscribers").value
        self.observers_ready = self.min_action_subscribers <= 0
        self.observers_timer = None if self.observers_ready else wall_timer(self, 0.02, self._release_held)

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
        """Whether the action topic's required subscribers are matched (checked until they first are)."""
        if not self.observers_ready:
            matched = self.action_pub.get_subscription_count()
            if matched >= self.min_action_subscribers:
                self.observers_ready = True
                self.observers_timer.cancel()
            elif self.held is not None:
                self.log.warn("held", f"holding step {self.held.step}: the action topic has {matched} of "
                           f"{self.min_action_subscribers} required subscribers")
        return self.observers_ready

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
        action = np.asarray(self.actor.act(x), np.float32)
        if self.explore and self.sigma > 0:
            action = np.clip(action + self.rng.normal(0.0, self.sigma, action.shape), -1.0, 1.0).astype(np.float32)
        msg = Action(robot_id=self.robot_id, episode=obs.episode, step=obs.step,
                     policy_version=self.version or 0)
        msg.header.stamp = obs.header.stamp
        msg.header.frame_id = f"robot{self.robot_id}/base_link"
        msg.data = to_field(action)
        self.action_pub.publish(msg)
        self.answered = (obs.episode, obs.step)
        self.counts["actions"] += 1

    def _on_weights(self, msg: ActorWeights) -> None:
        try:
            actor = unpack_actor(msg, self.robot_id, self.version, self.actor)
        except WeightsRejected as why:
            self.counts["weights_rejected"] += 1
            self.log.warn("weights", f"refused actor weights version {msg.version}: {why}; "
                                     f"keeping version {self.version}")
            return
        self.actor, self.version, self.sigma = actor, msg.version, float(msg.exploration_sigma)
        self.counts["weights_accepted"] += 1
        self._release_held()

    def _on_peer_action(self, peer: int, msg: Action) -> None:
        self.peer_steps[peer] = (msg.episode, msg.step)

    def _log_status(self) -> None:
        peers = ", ".join(f"{p}: ep {e} step {s}" for p, (e, s) in sorted(self.peer_steps.items())) or "none yet"
        policy = "no policy yet" if self.version is None else f"policy v{self.version}"
        self.get_logger().info(f"{policy}, {self.counts}, peers last acted: {peers}")


def parse_robot_id(argv: list[str]) -> int | None:
    """The `--id N` of `ros2 run tdec_policy agent --id N` (ROS arguments are left to rclpy)."""
    parser = argparse.ArgumentParser(prog="agent", description="one robot's policy node")
    parser.add_argument("--id", type=int, dest="robot_id", help="robot id 1..N (namespace /robot<id>)")
    known, _ = parser.parse_known_args(remove_ros_args(argv)[1:])
    if known.robot_id is not None and known.robot_id < 1:
        parser.error("--id must be 1 or more")
    return known.robot_id


def main(args: list[str] | None = None) -> None:
    argv = sys.argv if args is None else args
    robot_id = parse_robot_id(argv)
    init(robot_node_args(argv, robot_id or 1))  # `-r __ns:=/fleet1` puts it in /fleet1/robot<id>
    run_node(AgentNode(robot_id))


if __name__ == "__main__":
    main()
