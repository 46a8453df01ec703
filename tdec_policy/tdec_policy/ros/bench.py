"""ROS-graph figures for `tdec bench`: lockstep steps/s, action round trip, training throughput, and a soak.

Measured beside the headless core in the same run, so the ratio is meaningful on a noisy machine:

* ``graph_steps_per_second``: the world node and N agent nodes as separate processes in lockstep
  (markers off), actors with random weights sent by this process; steps/s over the episodes after
  the first (start-up excluded), from the world's EpisodeStats.
* ``headless_steps_per_second``: the same scenario and N actors stepped in one Python loop.
* ``action_round_trip``: this process publishes an observation to one agent process and times the
  answer, observation published -> action received, for many sequential pings.
* ``graph_training``: world + 3 agents + trainer (UTD 1), transitions learned per second once
  updates run, beside headless ``tdec train`` (``core.bench.training_throughput``) measured in the
  same run, with each process's CPU share over the window (where the time goes).
* ``fleet_training``: the same with K fleets (world + 3 agents each, in ``fleet<k>``) feeding one
  trainer (``fleets:=[...]``), for K = 1 and 2: transitions learned per second over all fleets, each
  world's steps/s and each process's CPU share.
* ``soak``: 100,000 lockstep steps of the training graph while one bystander reader of a training
  topic is SIGSTOPped for 30 s in the middle: transitions missing at the trainer, steps/s before,
  during and after the stall.

:data:`BENCHMARKS` and :func:`format_results` mirror ``tdec_policy.core.bench``'s; the ``tdec bench``
command composes the two.

``python -m tdec_policy.ros.bench bystander TOPIC`` is the soak's bystander: a plain subscriber
(reliable, depth 10, as `ros2 topic echo` reads) that counts.
"""

from __future__ import annotations

import array
import contextlib
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from tdec_policy.core.bench import training_throughput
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

        from tdec_sim.ros.plumbing import use_dds_profile

        self.context = Context()
        use_dds_profile()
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


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a live process (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _TrainingGraph:
    """World + N agents + trainer as processes (the stock graph, markers off), watched from this process.

    ``fleets`` K > 1: K worlds with their agents, in ``/fleet1`` .. ``/fleetK`` (seeds 1..K), and one
    trainer learning from all (its sums on /trainer/stats).
    """

    def __init__(self, name: str, log_dir: str, trainer_params: list[str], world_params: list[str] = (),
                 num_agents: int = 3, fleets: int = 1) -> None:
        from tdec_msgs.msg import EpisodeStats, TrainingStats
        from tdec_policy.ros.graph_params import fleet_names
        from tdec_sim.ros.plumbing import STATS_QOS, fleet_remaps

        self.lease = acquire_domain()
        os.environ.update(ROS_DOMAIN_ID=str(self.lease.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        self.group = ProcessGroup(f"{log_dir}/{name}", env={**os.environ})
        self.bench = _BenchNode()
        self.episodes: list[tuple[float, int]] = []  # (arrival, steps), every fleet's
        self.stats: list[tuple[float, object]] = []
        names = fleet_names(fleets)
        for fleet in names:
            topic = f"/{fleet}/world/episode_stats" if fleet else "/world/episode_stats"
            self.bench.node.create_subscription(EpisodeStats, topic,
                                                lambda m: self.episodes.append((time.perf_counter(), m.steps)),
                                                STATS_QOS)
        self.bench.node.create_subscription(TrainingStats, "/trainer/stats",
                                            lambda m: self.stats.append((time.perf_counter(), m)), STATS_QOS)
        n = f"num_agents:={num_agents}"
        several = [f"fleets:=[{', '.join(names)}]"] if fleets > 1 else []
        self.procs = {"trainer": self.group.ros2_run(
            "tdec_policy", "trainer", "--ros-args", "-p", n,
            *[a for x in [*trainer_params, *several] for a in ("-p", x)], name="trainer")}
        for k, fleet in enumerate(names, start=1):
            prefix, remaps = (f"{fleet}-" if fleet else ""), fleet_remaps(fleet)
            for rid in range(1, num_agents + 1):
                self.procs[f"{prefix}agent{rid}"] = self.group.ros2_run(
                    "tdec_policy", "agent", "--id", str(rid), "--ros-args", "-p", n, "-p", f"seed:={k}", *remaps,
                    name=f"{prefix}agent{rid}")
            self.procs[f"{prefix}world"] = self.group.ros2_run(
                "tdec_sim", "world", "--ros-args", "-p", n, "-p", "marker_period:=0.0", "-p", "odom_period:=0.02",
                "-p", f"seed:={k}", *[a for x in world_params for a in ("-p", x)], *remaps, name=f"{prefix}world")

    def spin_until(self, condition, timeout: float, what: str) -> None:
        self.bench.spin_until(condition, timeout, what)

    def transitions(self) -> int:
        return self.stats[-1][1].transitions if self.stats else 0

    def steps(self) -> int:
        return sum(steps for _, steps in self.episodes)

    def cpu(self) -> dict[str, float]:
        return {name: _cpu_seconds(proc.pid) for name, proc in self.procs.items() if proc.poll() is None}

    def close(self) -> None:
        self.group.stop_all()
        self.bench.close()
        self.lease.release()


def graph_training(transitions: int = 3000, warmup: int = 300, log_dir: str = "/tmp/tdec-bench") -> dict:
    """Transitions learned per second by world + 3 agents + trainer at UTD 1, with each process's CPU share."""
    graph = _TrainingGraph("training", log_dir, ["learning_starts:=64", "stats_period:=0.25"])
    try:
        graph.spin_until(lambda: graph.transitions() >= warmup, 300, f"{warmup} transitions learned")
        t0, first, cpu0 = graph.stats[-1][0], graph.stats[-1][1], graph.cpu()
        graph.spin_until(lambda: graph.transitions() >= warmup + transitions, 600, f"{transitions} more transitions")
        t1, last, cpu1 = graph.stats[-1][0], graph.stats[-1][1], graph.cpu()
        seconds = t1 - t0
        rate = (last.transitions - first.transitions) / seconds
        cores = {name: (cpu1[name] - cpu0[name]) / seconds for name in cpu1 if name in cpu0}
        return {"transitions_per_s": rate, "updates_per_s": (last.updates - first.updates) / seconds,
                "missing": last.missing_transitions, "cores": cores}
    finally:
        graph.close()


def fleet_training(fleet_counts: tuple[int, ...] = (1, 2), transitions: int = 3000, warmup: int = 300,
                   log_dir: str = "/tmp/tdec-bench") -> dict:
    """Transitions learned per second by one trainer (UTD 1) fed by K fleets of world + 3 agents, for each K.

    The window starts once ``warmup`` transitions are learned (updates run from transition 64) and
    spans ``transitions`` more; per-process CPU shares over it say where the machine's cores went.
    """
    rows = []
    for fleets in fleet_counts:
        graph = _TrainingGraph(f"fleets{fleets}", log_dir, ["learning_starts:=64", "stats_period:=0.25"],
                               fleets=fleets)
        try:
            graph.spin_until(lambda g=graph: g.transitions() >= warmup, 300, f"{warmup} transitions learned")
            t0, first, cpu0 = graph.stats[-1][0], graph.stats[-1][1], graph.cpu()
            graph.spin_until(lambda g=graph: g.transitions() >= warmup + transitions, 900,
                             f"{transitions} more transitions")
            t1, last, cpu1 = graph.stats[-1][0], graph.stats[-1][1], graph.cpu()
            seconds = t1 - t0
            rows.append({"fleets": fleets, "seconds": seconds,
                         "transitions_per_s": (last.transitions - first.transitions) / seconds,
                         "updates_per_s": (last.updates - first.updates) / seconds,
                         "missing": last.missing_transitions, "misaligned": last.misaligned_messages,
                         "cores": {name: (cpu1[name] - cpu0[name]) / seconds for name in cpu1 if name in cpu0},
                         "load_average": os.getloadavg()[0]})
        finally:
            graph.close()
    return {"rows": rows, "cpus": os.cpu_count()}


def format_fleet_training(figures: dict) -> list[str]:
    lines = [f"one trainer (UTD 1) fed by K fleets of world + 3 agents, on {figures['cpus']} cores:"]
    for r in figures["rows"]:
        trainer = r["cores"].get("trainer", 0.0)
        fleets = sum(share for name, share in r["cores"].items() if name != "trainer")
        rate = r["transitions_per_s"]
        lines.append(f"  K={r['fleets']}: {rate:.0f} transitions learned/s "
                     f"({r['updates_per_s']:.0f} updates/s, {r['missing']} missing, {r['misaligned']} misaligned, "
                     f"over {r['seconds']:.0f} s); cores: trainer {trainer:.2f}, worlds + agents {fleets:.2f}; "
                     f"CPU per transition: trainer {1e3 * trainer / rate:.1f} ms, worlds + agents "
                     f"{1e3 * fleets / rate:.1f} ms; load average {r['load_average']:.1f}")
    return lines


def _bystander(topic: str) -> None:
    """The soak's bystander process: reads TOPIC like `ros2 topic echo` and prints a count every second."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from tdec_msgs.msg import Observation
    from tdec_sim.ros.plumbing import use_dds_profile

    use_dds_profile()
    rclpy.init()
    node = rclpy.create_node("bystander")
    count = [0]
    node.create_subscription(Observation, topic, lambda _: count.__setitem__(0, count[0] + 1),
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    node.create_timer(1.0, lambda: print(count[0], flush=True))
    with contextlib.suppress(KeyboardInterrupt):
        rclpy.spin(node)


def soak(steps: int = 100_000, stall: float = 30.0, log_dir: str = "/tmp/tdec-bench", recorder: bool = False) -> dict:
    """``steps`` lockstep steps of the training graph; a bystander SIGSTOPped for ``stall`` seconds mid-run.

    The bystander reads /robot1/observation like `ros2 topic echo`, or (``recorder``) is a recorder of
    every topic. The world starts once the trainer reads the rewards, so the trainer can have every step.
    """
    graph = _TrainingGraph("soak", log_dir, ["stats_period:=0.5"], [f"max_episodes:={steps // 50}",
                                                                     "min_reward_subscribers:=1"])
    if recorder:
        bag = Path(log_dir) / "soak" / "bag"
        if bag.exists():
            import shutil

            shutil.rmtree(bag)
        bystander = graph.group.ros2_run("tdec_policy", "record", "--ros-args", "-p", f"output:={bag}",
                                         name="bystander")
    else:
        bystander = graph.group.start([sys.executable, "-m", "tdec_policy.ros.bench", "bystander",
                                       "/robot1/observation"], name="bystander")
    try:
        graph.spin_until(lambda: graph.steps() >= steps // 2, 3600, f"{steps // 2} steps")
        stopped_at, stopped_steps = time.perf_counter(), graph.steps()
        os.kill(bystander.pid, signal.SIGSTOP)
        try:
            graph.spin_until(lambda: time.perf_counter() - stopped_at >= stall, stall + 60, "the stall")
        finally:
            os.kill(bystander.pid, signal.SIGCONT)
        continued_at, continued_steps = time.perf_counter(), graph.steps()
        graph.spin_until(lambda: graph.procs["world"].poll() is not None, 3600, f"the world's {steps} steps")
        graph.spin_until(lambda: graph.transitions() >= steps - 1, 600, "the trainer to learn every step")
        ended, final = graph.episodes[-1][0], graph.stats[-1][1]
        start = graph.episodes[0][0]
        first_steps = graph.episodes[0][1]
        alive = bystander.poll() is None
        return {"steps": graph.steps(), "transitions": final.transitions, "missing": final.missing_transitions,
                "misaligned": final.misaligned_messages, "bystander_alive": alive, "stall_s": continued_at - stopped_at,
                "before_steps_per_s": (stopped_steps - first_steps) / (stopped_at - start),
                "during_steps_per_s": (continued_steps - stopped_steps) / (continued_at - stopped_at),
                "after_steps_per_s": (graph.steps() - continued_steps) / (ended - continued_at),
                "bystander": "recorder of every topic" if recorder else "reader of /robot1/observation"}
    finally:
        graph.close()


def ros_figures(agent_counts: tuple[int, ...] = (3, 8)) -> dict:
    """Every ROS figure of `tdec bench`, each beside its headless counterpart measured in the same run."""
    rows = []
    for n in agent_counts:
        headless = headless_steps_per_second(n)
        graph = graph_steps_per_second(n)
        rows.append({"num_agents": n, "graph_steps_per_s": graph, "headless_steps_per_s": headless,
                     "graph_over_headless": graph / headless})
    return {"lockstep": rows, "round_trip": action_round_trip()}


def training_figures() -> dict:
    """The graph's training throughput beside headless `tdec train`, measured back to back in one run."""
    before = training_throughput()["steps_per_s"]  # headless before and after: the machine's load drifts
    graph = graph_training()
    after = training_throughput()["steps_per_s"]
    headless = (before + after) / 2
    return {"graph": graph, "headless_steps_per_s": headless, "headless_before_after": [before, after],
            "graph_over_headless": graph["transitions_per_s"] / headless}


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


def format_training_figures(figures: dict) -> list[str]:
    g = figures["graph"]
    cores = ", ".join(f"{name} {share:.2f}" for name, share in sorted(g["cores"].items()))
    return [f"training over ROS 2 (world + 3 agents + trainer, UTD 1): {g['transitions_per_s']:.0f} transitions "
            f"learned/s vs headless tdec train {figures['headless_steps_per_s']:.0f} steps/s (mean of "
            f"{figures['headless_before_after'][0]:.0f} before, {figures['headless_before_after'][1]:.0f} after): "
            f"{figures['graph_over_headless']:.2f}x ({g['missing']} missing)",
            f"  cores used per process over that window: {cores}"]


def format_soak(s: dict) -> list[str]:
    return [f"soak: {s['steps']} lockstep steps, bystander ({s['bystander']}) SIGSTOPped {s['stall_s']:.0f} s "
            f"mid-run: trainer {s['transitions']} transitions, {s['missing']} missing, {s['misaligned']} misaligned; "
            f"steps/s before {s['before_steps_per_s']:.0f}, during {s['during_steps_per_s']:.0f}, "
            f"after {s['after_steps_per_s']:.0f}; bystander alive {s['bystander_alive']}"]


BENCHMARKS: dict[str, Callable[[], dict]] = {
    "ros_graph": ros_figures,  # lockstep steps/s (N = 3, 8) beside the headless core, and the action round trip
    "ros_training": training_figures,  # transitions learned/s by the graph beside headless training
    "fleets": fleet_training,  # transitions learned/s by one trainer fed by 1 and by 2 fleets (`--only fleets`)
    "soak": soak,  # 100,000 lockstep steps with a bystander stopped for 30 s mid-run (`--only soak`)
}


def format_results(results: dict[str, dict]) -> str:
    """Human-readable lines for the results of :data:`BENCHMARKS` (names it does not know are skipped)."""
    formatters = {"ros_graph": format_ros_figures, "ros_training": format_training_figures,
                  "fleets": format_fleet_training, "soak": format_soak}
    return "\n".join(line for name, format_one in formatters.items() if name in results
                     for line in format_one(results[name]))


if __name__ == "__main__" and sys.argv[1:2] == ["bystander"]:
    _bystander(sys.argv[2])
