"""The deploy node on standard messages: a checkpoint driving the world through Odometry, PoseArray and Twist.

The checkpoint is a real `tdec train` checkpoint (one episode) whose actors are overwritten with a
hand-set policy that steers robot i to target i (a = tanh(3 (T_i - A_i) - 1.5 v), through ReLU
layers): unlike a briefly trained one it moves every robot across the room and stops it on its
target (95 % success over tdec eval's 20 episodes), so the comparison with the headless evaluation
depends on the deploy path getting observations, rate and dynamics right.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from geometry_msgs.msg import Pose, PoseArray, Twist
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile
from test_world_node import world_args

from harness import Probe
from tdec_msgs.msg import EpisodeStats
from tdec_msgs.srv import ResetSimulation
from tdec_policy.core.checkpoint import save_learner
from tdec_policy.core.config import paper_defaults
from tdec_policy.core.evaluate import TEST_SEED_BASE
from tdec_policy.core.train import load_run, train
from tdec_policy.ros.launching import executable_path
from tdec_sim.ros.plumbing import STATS_QOS

ROBOTS = 3
EPISODES = 20
STANDARD_TYPES = {"nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseArray", "geometry_msgs/msg/Twist",
                  "rosgraph_msgs/msg/Clock", "rcl_interfaces/msg/Log", "rcl_interfaces/msg/ParameterEvent"}


def steer_to_own_target(obs_dim: int, hidden: tuple[int, ...], robot: int, kp: float = 3.0, kd: float = 1.5) -> dict:
    """Actor weights computing tanh(kp (T_robot - A) - kd v): u and -u through ReLU, recombined at the output."""
    w1, w2, w3 = torch.zeros(hidden[0], obs_dim), torch.zeros(hidden[1], hidden[0]), torch.zeros(2, hidden[1])
    for axis in range(2):
        w1[axis, 4 + 2 * (robot - 1) + axis], w1[axis, 2 + axis] = kp, -kd  # T_robot - A_i, own velocity
        w1[2 + axis] = -w1[axis]
        w3[axis, axis], w3[axis, 2 + axis] = 1.0, -1.0
    w2[:4, :4] = torch.eye(4)
    return {"layers.0.weight": w1, "layers.0.bias": torch.zeros(hidden[0]), "layers.2.weight": w2,
            "layers.2.bias": torch.zeros(hidden[1]), "layers.4.weight": w3, "layers.4.bias": torch.zeros(2)}


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("deploy") / "run"
    train_cfg, algo_cfg = paper_defaults("navigation")
    train(dataclasses.replace(train_cfg, episodes=1, eval_interval=0, tensorboard=False, progress=False), algo_cfg, out)
    run, _ = load_run(out)
    with torch.no_grad():  # into the learner's actor ensemble (weights stored [in, out]), in place
        for rid in range(1, ROBOTS + 1):
            state = steer_to_own_target(run.spec.obs_dim, run.algo_cfg.hidden_sizes, rid)
            for j, layer in enumerate(run.learner.actor.layers):
                layer.weight[rid - 1].copy_(state[f"layers.{2 * j}.weight"].t())
                layer.bias[rid - 1, 0].copy_(state[f"layers.{2 * j}.bias"])
    save_learner(out, run.train_cfg, run.algo_cfg, run.spec, run.learner, run.episode, run.wall_time, with_replay=False)
    return out


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    yield p
    p.close()


@pytest.mark.cross_cpu
def test_deployed_checkpoint_on_twist_scores_what_tdec_eval_scores(processes, probe, checkpoint: Path):
    headless = subprocess.Popen([str(executable_path("tdec_policy", "tdec")), "eval", str(checkpoint),
                                 "--episodes", str(EPISODES)], stdout=subprocess.PIPE, text=True)
    stats = probe.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
    twists = {rid: probe.collect(Twist, f"/robot{rid}/cmd_vel", QoSProfile(depth=10)) for rid in range(1, ROBOTS + 1)}
    for rid in range(1, ROBOTS + 1):
        processes.ros2_run("tdec_policy", "deploy", "--id", str(rid), "--ros-args", "-p", f"checkpoint:={checkpoint}",
                           "-p", "use_sim_time:=true", name=f"deploy{rid}")
    # tdec eval's episodes: seeds TEST_SEED_BASE + j. 50 steps/s of 0.1 s: simulated time runs 5x wall time.
    world = processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation_realtime.yaml", num_agents=ROBOTS, rate=50.0, seed=TEST_SEED_BASE, seed_each_episode=True,
        max_episodes=EPISODES, marker_period=0.0))
    probe.spin_until(lambda: all(any(t.linear.x or t.linear.y for t in ts) for ts in twists.values()), 60,
                     "every deploy node to drive its robot")
    # The deploy nodes are up: restart from tdec eval's first episode (episode counter, time and seed).
    reset = probe.node.create_client(ResetSimulation, "/world/reset")
    probe.spin_until(reset.service_is_ready, 10, "the reset service")
    before = len(stats)
    future = reset.call_async(ResetSimulation.Request(scope=ResetSimulation.Request.SCOPE_ALL, seed=TEST_SEED_BASE))
    probe.spin_until(future.done, 10, "the reset")
    probe.spin_until(lambda: world.poll() is not None, 180, f"the world to run {EPISODES} episodes")
    assert world.returncode == 0
    deployed = stats[-EPISODES:]
    assert len(stats) - before >= EPISODES and [e.episode for e in deployed] == list(range(EPISODES))

    nodes = [(n, ns) for n, ns in probe.node.get_node_names_and_namespaces() if n == "deploy"]
    assert sorted(nodes) == [("deploy", f"/robot{rid}") for rid in range(1, ROBOTS + 1)]
    for name, ns in nodes:  # no tdec message on this path
        endpoints = (probe.node.get_subscriber_names_and_types_by_node(name, ns)
                     + probe.node.get_publisher_names_and_types_by_node(name, ns))
        assert {t for _, types in endpoints for t in types} <= STANDARD_TYPES, endpoints

    headless_out, _ = headless.communicate(timeout=120)
    reference = json.loads(headless_out.strip().splitlines()[-1])["mean_return"]
    returns = np.array([e.holistic_return for e in deployed])
    print(f"\ndeploy over Twist: mean return {returns.mean():.1f} over {EPISODES} episodes "
          f"({sum(e.success for e in deployed)} successes, {sum(e.missing_actions for e in deployed)} of "
          f"{EPISODES * 50 * ROBOTS} robot-steps with no command); headless tdec eval {reference:.1f}")
    assert abs(returns.mean() - reference) <= 0.15 * abs(reference)


class RobotStack:
    """Stands in for a robot stack on wall time: odometry of 3 robots and the targets at 20 Hz."""

    def __init__(self, probe: Probe) -> None:
        self.probe = probe
        self.odom_pubs = {rid: probe.node.create_publisher(Odometry, f"/robot{rid}/odom", QoSProfile(depth=10))
                          for rid in range(1, ROBOTS + 1)}
        self.targets_pub = probe.node.create_publisher(PoseArray, "/targets", QoSProfile(depth=10))
        self.positions = {1: (0.0, 0.0), 2: (-0.5, -0.5), 3: (0.5, -0.5)}
        self.targets = [(0.5, 0.5), (-0.5, 0.5), (0.0, -0.8)]
        self.yaw, self.body_velocity = 0.0, (0.0, 0.0)  # robot 1's heading and base_link twist
        self.silent: set[str] = set()
        self.targets_frame = "world"
        probe.node.create_timer(0.05, self.publish)

    def publish(self) -> None:
        stamp = self.probe.node.get_clock().now().to_msg()
        for rid, pub in self.odom_pubs.items():
            if f"robot{rid}" in self.silent:
                continue
            msg = Odometry()
            msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, "world", f"robot{rid}/base_link"
            msg.pose.pose.position.x, msg.pose.pose.position.y = self.positions[rid]
            yaw = self.yaw if rid == 1 else 0.0
            msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = np.sin(yaw / 2), np.cos(yaw / 2)
            if rid == 1:
                msg.twist.twist.linear.x, msg.twist.twist.linear.y = self.body_velocity
            pub.publish(msg)
        if "targets" not in self.silent:
            msg = PoseArray()
            msg.header.stamp, msg.header.frame_id = stamp, self.targets_frame
            msg.poses = [Pose() for _ in self.targets]
            for pose, (x, y) in zip(msg.poses, self.targets, strict=True):
                pose.position.x, pose.position.y = x, y
            self.targets_pub.publish(msg)

    def expected_command(self) -> np.ndarray:
        """Robot 1's cmd_vel in its base_link axes, computed independently of the deploy node."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        velocity = np.array([[c, -s], [s, c]]) @ np.array(self.body_velocity)  # into the world frame
        action = np.tanh(3.0 * (np.array(self.targets[0]) - np.array(self.positions[1])) - 1.5 * velocity)
        command = 0.75 * velocity + 0.4503 * action  # v' = (1 - damping) v + B a
        return np.array([[c, s], [-s, c]]) @ command  # back into base_link


def test_deploy_converts_frames_and_stops_its_robot_on_stale_or_inconsistent_input(processes, probe, checkpoint):
    stack = RobotStack(probe)
    twists = probe.collect(Twist, "/robot1/cmd_vel", QoSProfile(depth=10))
    deploy = processes.ros2_run("tdec_policy", "deploy", "--id", "1", "--ros-args", "-p", f"checkpoint:={checkpoint}",
                                "-p", "rate:=20.0", "-p", "odom_timeout:=0.3", "-p", "targets_timeout:=0.5")

    def command() -> np.ndarray:
        return np.array([twists[-1].linear.x, twists[-1].linear.y])

    def wait_for(what: str, moving: bool) -> None:
        seen = len(twists)
        probe.spin_until(lambda: len(twists) > seen + 3 and (np.abs(command()).max() > 0) == moving, 20, what)

    for yaw, body_velocity in ((0.0, (0.0, 0.0)), (np.pi / 2, (0.2, 0.0))):
        stack.yaw, stack.body_velocity = yaw, body_velocity
        probe.spin_until(lambda: len(twists) > 3 and np.allclose(command(), stack.expected_command(), atol=2e-4), 20,
                         f"robot 1's command at heading {yaw:.2f} rad")
    stack.silent = {"robot2"}
    wait_for("a stop once robot 2's odometry is older than odom_timeout", moving=False)
    stack.silent = set()
    wait_for("robot 1 to drive again", moving=True)
    stack.silent = {"targets"}
    wait_for("a stop once the targets are older than targets_timeout", moving=False)
    stack.silent, stack.targets_frame = set(), "map"
    wait_for("a stop while the targets are in another frame than the odometry", moving=False)
    log = processes.log_of(deploy)
    for reason in ("robot2/odom is", "the targets are", "must share one frame"):
        assert reason in log, f"the deploy node should say why it stopped: {reason!r}"
