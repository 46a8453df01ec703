"""ROS-graph figures for `tdec bench`: lockstep steps/s of world + N agents, and action round-trip latency.

Measured beside the headless core in the same run, so the ratio is meaningful on a noisy machine:

* ``graph_steps_per_second``: the world node and N agent nodes as separate processes in lockstep
  (markers off), actors with random weights sent by this process; steps/s over the episodes after
  the first (start-up excluded), from the world's EpisodeStats.
* ``headless_steps_per_second``: the same scenario and N actors stepped in one Python loop.
* ``action_round_trip``: this process publishes an observation to one agent process and times the
  answer, observation published -> action received, for many sequential pings.
"""

from __future__ import annotations

import array
import time

import numpy as np
import torch

from tdec_policy.core.nets import Actor
from tdec_policy.ros.launching import ProcessGroup, acquire_domain
from tdec_policy.ros.weights_msg import pack_actor
from tdec_sim.core.scenarios import make_env


def _actor_for(obs_dim: int, seed: int) -> Actor:
    torch.manual_seed(seed)
    return Actor(obs_dim, 2, (32, 32)).eval()


def headless_steps_per_second(num_agents: int, steps: int = 3000) -> float:
    """Env steps/s with N actors choosing every action, in one process (the graph's work without ROS)."""
    env = make_env("navigation", num_agents=num_agents, half_extent=max(1.0, (num_agents / 3) ** 0.5))
    obs, _ = env.reset(seed=0)
    actors = [_actor_for(env.observation_space(a).shape[0], i) for i, a in enumerate(env.possible_agents)]
    start = time.perf_counter()
    for _ in range(steps):
        actions = {a: np.asarray(actor.act(obs[a]), np.float32) for a, actor in zip(env.possible_agents, actors,
                                                                                    strict=True)}
        obs, _, terms, truncs, _ = env.step(actions)
        if any(truncs.values()) or any(terms.values()):
            obs, _ = env.reset()
    return steps / (time.perf_counter() - start)


class _BenchNode:
    """This process's participant: publishes actor weights, watches episode stats, pings an agent."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bench", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise TimeoutError(f"benchmark: timed out waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def publish_weights(self, num_agents: int, obs_dim: int) -> list:
        from tdec_msgs.msg import ActorWeights
        from tdec_sim.ros.plumbing import WEIGHTS_QOS

        pubs = []
        for rid in range(1, num_agents + 1):
            pub = self.node.create_publisher(ActorWeights, f"/robot{rid}/actor_weights", WEIGHTS_QOS)
            pub.publish(pack_actor(_actor_for(obs_dim, rid).state_dict(), rid, 1, "bench", 0.0))
            pubs.append(pub)
        return pubs

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def graph_steps_per_second(num_agents: int, episodes: int = 12, log_dir: str = "/tmp/tdec-bench") -> float:
    """Lockstep steps/s of the world node with N agent processes (world + agents only, no trainer)."""
    from tdec_msgs.msg import EpisodeStats
    from tdec_sim.ros.plumbing import STATS_QOS

    lease = acquire_domain()
    env = {"ROS_DOMAIN_ID": str(lease.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    import os

    os.environ.update(env)
    group = ProcessGroup(f"{log_dir}/graph{num_agents}", env={**os.environ})
    bench = _BenchNode()
    try:
        probe_env = make_env("navigation", num_agents=num_agents)
        obs_dim = probe_env.observation_space(probe_env.possible_agents[0]).shape[0]
        keep = bench.publish_weights(num_agents, obs_dim)
        arrivals: list[float] = []
        bench.node.create_subscription(EpisodeStats, "/world/episode_stats",
                                       lambda _: arrivals.append(time.perf_counter()), STATS_QOS)
        for rid in range(1, num_agents + 1):
            group.ros2_run("tdec_policy", "agent", "--id", str(rid), "--ros-args", "-p", f"num_agents:={num_agents}",
                           "-p", "status_period:=0.0", "-p", "follow_peers:=false", name=f"agent{rid}")
        half_extent = max(1.0, (num_agents / 3) ** 0.5)
        group.ros2_run("tdec_sim", "world", "--ros-args", "-p", f"num_agents:={num_agents}", "-p", "marker_period:=0.0",
                       "-p", "odom_period:=0.02",
                       "-p", f"max_episodes:={episodes}", "-p", "episode_length:=50", "-p",
                       f"half_extent:={half_extent}", name="world")
        bench.spin_until(lambda: len(arrivals) >= episodes, 300, f"{episodes} episodes of the N={num_agents} graph")
        del keep
        return (episodes - 1) * 50 / (arrivals[-1] - arrivals[0])
    finally:
        group.stop_all()
        bench.close()
        lease.release()


def action_round_trip(pings: int = 1000, log_dir: str = "/tmp/tdec-bench") -> dict[str, float]:
    """Observation published -> action received, through one agent process: median and p99 in microseconds."""
    import os

    from tdec_msgs.msg import Action, Observation
    from tdec_sim.ros.plumbing import TRAINING_QOS

    lease = acquire_domain()
    os.environ.update(ROS_DOMAIN_ID=str(lease.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    group = ProcessGroup(f"{log_dir}/latency", env={**os.environ})
    bench = _BenchNode()
    try:
        obs_dim = 14
        keep = bench.publish_weights(1, obs_dim)
        answered: dict[int, float] = {}
        obs_pub = bench.node.create_publisher(Observation, "/robot1/observation", TRAINING_QOS)
        bench.node.create_subscription(Action, "/robot1/action",
                                       lambda msg: answered.__setitem__(msg.step, time.perf_counter()), TRAINING_QOS)
        group.ros2_run("tdec_policy", "agent", "--id", "1", "--ros-args", "-p", "num_agents:=1", "-p",
                       "status_period:=0.0", name="agent")
        bench.spin_until(lambda: obs_pub.get_subscription_count() > 0, 60, "the agent to subscribe")
        rtts = []
        msg = Observation(robot_id=1)
        msg.data = array.array("f", [0.1] * obs_dim)
        for step in range(pings + 20):
            msg.step = step
            sent = time.perf_counter()
            obs_pub.publish(msg)
            bench.spin_until(lambda s=step: s in answered, 30, f"the answer to ping {step}")
            if step >= 20:  # the first answers wait for the policy to load
                rtts.append(answered[step] - sent)
        del keep
        us = np.array(rtts) * 1e6
        return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "pings": pings}
    finally:
        group.stop_all()
        bench.close()
        lease.release()


def ros_figures(agent_counts: tuple[int, ...] = (3, 8)) -> dict:
    """Every ROS figure of `tdec bench`, each beside its headless counterpart measured in the same run."""
    rows = []
    for n in agent_counts:
        headless = headless_steps_per_second(n)
        graph = graph_steps_per_second(n)
        rows.append({"num_agents": n, "graph_steps_per_s": graph, "headless_steps_per_s": headless,
                     "graph_over_headless": graph / headless})
    return {"lockstep": rows, "round_trip": action_round_trip()}


def format_ros_figures(figures: dict) -> list[str]:
    lines = ["ROS 2 graph, lockstep (world + N agent processes over Fast DDS) beside the headless core:",
             f"  {'N':>3} {'graph steps/s':>14} {'headless steps/s':>17} {'graph/headless':>15}"]
    for r in figures["lockstep"]:
        lines.append(f"  {r['num_agents']:>3} {r['graph_steps_per_s']:>14.0f} {r['headless_steps_per_s']:>17.0f} "
                     f"{r['graph_over_headless']:>15.2f}")
    rt = figures["round_trip"]
    lines.append(f"action round trip (observation published -> action received, {rt['pings']} pings): "
                 f"median {rt['median_us']:.0f} us, p99 {rt['p99_us']:.0f} us")
    return lines
