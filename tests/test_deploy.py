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
from rclpy.duration import Duration
from rclpy.qos import QoSProfile
from rclpy.time import Time
from test_world_node import world_args

from harness import Probe
from tdec_msgs.msg import EpisodeStats
from tdec_msgs.srv import ResetSimulation
from tdec_policy.core.checkpoint import save_learner
from tdec_policy.core.config import paper_defaults
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_policy.core.train import load_run, train
from tdec_policy.ros.launching import executable_path
from tdec_sim.core.dynamics import DRIVES
from tdec_sim.ros.plumbing import STATS_QOS, fleet_remaps

ROBOTS = 3
EPISODES = 20
C_EPISODES = 20
B_EPISODES = 20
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


def headless_eval(checkpoint: Path, episodes: int, **env_kwargs: object) -> subprocess.Popen:
    """`tdec eval` on tdec eval's seeds (TEST_SEED_BASE + j), started now, read with ``headless_result``."""
    return subprocess.Popen([str(executable_path("tdec_policy", "tdec")), "eval", str(checkpoint), "--episodes",
                             str(episodes), "--env-kwargs", json.dumps(env_kwargs)], stdout=subprocess.PIPE, text=True)


def headless_result(run: subprocess.Popen) -> dict:
    out, _ = run.communicate(timeout=300)
    assert run.returncode == 0
    return json.loads(out.strip().splitlines()[-1])


@dataclasses.dataclass
class Deployment:
    """A realtime world and one deploy node per robot in fleet ``namespace``, running tdec eval's episodes."""

    world: subprocess.Popen
    deploys: list[subprocess.Popen]
    stats: list
    twists: dict
    namespace: str
    drive: str
    episodes: int


def start_deployment(processes, probe: Probe, checkpoint: Path, robots: int, episodes: int, namespace: str = "",
                     drive: str = "holonomic", scenario: str = "navigation") -> Deployment:
    """Start a realtime world and one deploy node per robot in fleet ``namespace`` (its own /clock): 50 steps/s of
    0.1 s, so simulated time runs 5x wall time. Several deployments run side by side, one per namespace."""
    ns = f"/{namespace}" if namespace else ""
    stats = probe.collect(EpisodeStats, f"{ns}/world/episode_stats", STATS_QOS)
    twists = {rid: probe.collect(Twist, f"{ns}/robot{rid}/cmd_vel", QoSProfile(depth=10))
              for rid in range(1, robots + 1)}
    remaps = fleet_remaps(namespace)
    deploys = [processes.ros2_run("tdec_policy", "deploy", "--id", str(rid), "--ros-args", "-p",
                                  f"checkpoint:={checkpoint}", "-p", "use_sim_time:=true", "-p", f"drive:={drive}",
                                  *remaps, name=f"{namespace or 'root'}-deploy{rid}")
               for rid in range(1, robots + 1)]
    world = processes.ros2_run("tdec_sim", "world", *world_args(  # -p: the YAML's `world:` misses a namespaced world
        "navigation_realtime.yaml", scenario=scenario, mode="realtime", num_agents=robots, rate=50.0,
        seed=TEST_SEED_BASE, seed_each_episode=True, max_episodes=episodes, marker_period=0.0, drive=drive), *remaps,
        name=f"{namespace or 'root'}-world")
    return Deployment(world, deploys, stats, twists, ns, drive, episodes)


def finish_deployments(probe: Probe, deployments: list[Deployment]) -> list[list[EpisodeStats]]:
    """Once every deploy node drives its robot, restart each world from tdec eval's first episode (episode counter,
    time and seed) and wait for its episodes; returns each deployment's episodes."""
    for d in deployments:
        probe.spin_until(lambda d=d: all(any(t.linear.x or t.linear.y or t.angular.z for t in ts)
                                         for ts in d.twists.values()),
                         90, f"every deploy node to drive its robot ({d.drive})")
    starts = []
    for d in deployments:
        reset = probe.node.create_client(ResetSimulation, f"{d.namespace}/world/reset")
        probe.spin_until(reset.service_is_ready, 10, "the reset service")
        starts.append(len(d.stats))
        future = reset.call_async(ResetSimulation.Request(scope=ResetSimulation.Request.SCOPE_ALL, seed=TEST_SEED_BASE))
        probe.spin_until(future.done, 10, "the reset")
    episodes = []
    for d, before in zip(deployments, starts, strict=True):
        probe.spin_until(lambda d=d: d.world.poll() is not None, 60 + 4 * d.episodes,
                         f"the world to run {d.episodes} episodes")
        assert d.world.returncode == 0
        deployed = d.stats[-d.episodes:]
        assert len(d.stats) - before >= d.episodes and [e.episode for e in deployed] == list(range(d.episodes))
        episodes.append(deployed)
    return episodes


def deployed_episodes(processes, probe: Probe, checkpoint: Path, robots: int, episodes: int, namespace: str = "",
                      drive: str = "holonomic", scenario: str = "navigation"
                      ) -> tuple[list[EpisodeStats], list[subprocess.Popen]]:
    """tdec eval's episodes (seeds TEST_SEED_BASE + j) of a realtime world driven by one deploy node per robot.
    Returns the episodes and the deploy nodes' processes."""
    deployment = start_deployment(processes, probe, checkpoint, robots, episodes, namespace, drive, scenario)
    return finish_deployments(probe, [deployment])[0], deployment.deploys


def deployed_on_each_drive(processes, probe: Probe, checkpoint: Path, robots: int, episodes: int
                           ) -> dict[str, list[EpisodeStats]]:
    """The same episodes deployed on each drive at once, one fleet per drive (namespaces holonomic, differential)."""
    running = [start_deployment(processes, probe, checkpoint, robots, episodes, namespace=drive, drive=drive)
               for drive in DRIVES]
    return dict(zip(DRIVES, finish_deployments(probe, running), strict=True))


def summary(episodes: list[EpisodeStats]) -> str:
    returns = np.array([e.holistic_return for e in episodes])
    return (f"{sum(e.success for e in episodes)}/{len(episodes)} successes, mean return {returns.mean():.1f} "
            f"(sd {returns.std():.1f})")


@pytest.mark.realtime
@pytest.mark.cross_cpu
def test_deployed_checkpoint_on_twist_scores_what_tdec_eval_scores_on_either_drive(processes, probe, checkpoint):
    """Holonomic robots beside unicycles steered by the law, one fleet each at once (both on tdec eval's seeds).

    The hand-set policy succeeds often enough (95 % over these 20 episodes) for a success ratio to mean
    something: the differential robots must keep 85 % of the holonomic successes.
    """
    headless = {drive: headless_eval(checkpoint, EPISODES, drive=drive) for drive in DRIVES}
    deployed = deployed_on_each_drive(processes, probe, checkpoint, ROBOTS, EPISODES)
    holonomic, differential = deployed["holonomic"], deployed["differential"]
    nodes = [(n, ns) for n, ns in probe.node.get_node_names_and_namespaces() if n == "deploy"]
    assert sorted(nodes) == sorted(("deploy", f"/{drive}/robot{rid}") for drive in DRIVES
                                   for rid in range(1, ROBOTS + 1))
    for name, ns in nodes:  # no tdec message on this path
        endpoints = (probe.node.get_subscriber_names_and_types_by_node(name, ns)
                     + probe.node.get_publisher_names_and_types_by_node(name, ns))
        assert {t for _, types in endpoints for t in types} <= STANDARD_TYPES, endpoints

    for drive, deployed in (("holonomic", holonomic), ("differential", differential)):
        reference = headless_result(headless[drive])["mean_return"]
        returns = np.array([e.holistic_return for e in deployed])
        print(f"\ndeploy over Twist, {drive}: {summary(deployed)} ({sum(e.missing_actions for e in deployed)} of "
              f"{EPISODES * 50 * ROBOTS} robot-steps with no command); headless tdec eval {reference:.1f}")
        assert abs(returns.mean() - reference) <= 0.15 * abs(reference)
    assert sum(e.success for e in differential) >= 0.85 * sum(e.success for e in holonomic)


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
            self.publish_targets(stamp)

    def publish_targets(self, stamp, injected: bool = False) -> None:
        msg = PoseArray()
        msg.header.stamp, msg.header.frame_id = stamp, self.targets_frame
        msg.poses = [Pose() for _ in self.targets]
        for pose, (x, y) in zip(msg.poses, self.targets, strict=True):
            pose.position.x, pose.position.y = x, y
        self.targets_pub.publish(msg)
        if not injected:
            self.last_targets_stamp = stamp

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

    # A PoseArray stamped as the last one, or older, is a logged, counted rejection (sent until the log shows it).
    stack.targets_frame = "world"

    def rejected(kind: str, age: float) -> bool:
        stamp = (Time.from_msg(stack.last_targets_stamp) - Duration(seconds=age)).to_msg()
        stack.publish_targets(stamp, injected=True)
        return f"rejected a {kind} PoseArray" in processes.log_of(deploy)

    for kind, age in (("duplicate", 0.0), ("reordered", 0.2)):
        probe.spin_until(lambda kind=kind, age=age: rejected(kind, age), 20, f"the deploy to reject a {kind} PoseArray")
    wait_for("robot 1 to drive on the fresh targets", moving=True)


def published_pick(sim: str, algo: str = "madpg_tdec") -> Path:
    """The best model the results folder ``sim`` publishes for ``algo`` (what `tdec reproduce` picked)."""
    folder = Path(__file__).resolve().parents[1] / "results" / sim
    return folder / json.loads((folder / "results.json").read_text())["algorithms"][algo]["best_model"]["file"]


def deployed_on_both_drives(processes, probe: Probe, pick: Path, label: str) -> dict[str, list[EpisodeStats]]:
    """B_EPISODES of ``pick`` deployed on each drive (one fleet per drive), each asserted to score within 15 % of
    its headless return on the same seeds; returns each drive's episodes."""
    headless = {drive: headless_eval(pick, B_EPISODES, drive=drive) for drive in DRIVES}
    deployed = deployed_on_each_drive(processes, probe, pick, ROBOTS, B_EPISODES)
    for drive in DRIVES:
        reference = headless_result(headless[drive])
        print(f"\n{label} deployed, {drive}: {summary(deployed[drive])}; headless on the same seeds: "
              f"{reference['success_rate']:.1%} success, mean return {reference['mean_return']:.1f}")
        mean = np.mean([e.holistic_return for e in deployed[drive]])
        assert abs(mean - reference["mean_return"]) <= 0.15 * abs(reference["mean_return"])
    return deployed


@pytest.mark.realtime
@pytest.mark.cross_cpu
def test_the_published_c_pick_deployed_with_estimated_target_velocities_scores_its_headless_return(
        processes, probe):
    """C's policies observe the targets' velocities: deploy estimates them from the PoseArrays' stamps.

    The README's C pick, a residual policy on the assign-and-steer controller: its actor sorts its inputs by distance
    and adds the controller's PD law towards the robot's assigned target, which reads the estimated target velocity
    too. The paper's C pick (madpg_tdec) reads the same estimates through the same deploy node; its headless score is
    re-tested in test_published_models.py, and the B tests deploy both kinds of actor."""
    sim, algo = "experiments/residual_on_controller/C", "mappo_tdec"
    pick = published_pick(sim, algo)
    headless = headless_eval(pick, C_EPISODES)
    deployed, deploys = deployed_episodes(processes, probe, pick, 4, C_EPISODES, scenario="dynamic_targets")
    reference = headless_result(headless)["mean_return"]
    returns = np.array([e.holistic_return for e in deployed])
    print(f"\n{sim} {algo} pick deployed (target velocities by finite differences): {summary(deployed)}; "
          f"headless tdec eval {reference:.1f} over the same {C_EPISODES} seeds")
    assert abs(returns.mean() - reference) <= 0.15 * abs(reference)
    for deploy in deploys:
        processes.stop(deploy)
        log = processes.log_of(deploy)
        assert "'jump'" in log.split("target arrays (estimator)")[-1], \
            "the last status line counts the new episodes' target jumps"


@pytest.mark.realtime
@pytest.mark.cross_cpu
def test_the_published_b_pick_deployed_on_differential_robots_against_holonomic_ones(processes, probe):
    """The B pick (7.6 % success over 1,000 trials) on three unicycles and on the holonomic world, same seeds.

    Its few successes (none in these 20 episodes headless, on either drive) make a success ratio noise at any
    budget a test can afford, so this test asserts returns: each deployed drive scores its headless
    return on the same seeds (the law is the one the scenario applies), and unicycles lose at most
    15 % of the holonomic return. The success ratio is measured headless over 5,000 episodes
    (docs/issue25_robots.md) and asserted on the hand-set policy above.
    """
    deployed = deployed_on_both_drives(processes, probe, published_pick("paper/B"), "B pick")
    means = {drive: np.mean([e.holistic_return for e in episodes]) for drive, episodes in deployed.items()}
    assert means["differential"] >= means["holonomic"] - 0.15 * abs(means["holonomic"])


@pytest.mark.realtime
@pytest.mark.cross_cpu
def test_the_published_mappo_pick_covers_the_targets_as_often_on_differential_robots(processes, probe):
    """The README's B pick, the learner beyond the paper as a residual policy on the assign-and-steer controller
    (98.3 % success over 1,000 test trials), deployed on three unicycles and on the holonomic world, same seeds:
    each drive scores its headless return, and the unicycles keep at least 85 % of the holonomic success rate
    (measured headless over the 1,000 test seeds: 98.4 % against 98.3 %; headless on these 20 seeds 19/20
    differential and 20/20 holonomic). Its egocentric input order and the controller's law travel in the deployed
    actor's state dict, so the deploy node acts as training did."""
    pick = published_pick("experiments/residual_on_controller/B", "mappo_tdec")
    deployed = deployed_on_both_drives(processes, probe, pick, "mappo pick")
    success = {drive: np.mean([e.success for e in episodes]) for drive, episodes in deployed.items()}
    assert success["holonomic"] >= 0.75, success
    assert success["differential"] >= 0.85 * success["holonomic"], success
