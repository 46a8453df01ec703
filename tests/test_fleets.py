"""Two fleets on one ROS domain, each in its namespace, started as `tdec graph --namespace` starts them."""

from __future__ import annotations

from argparse import Namespace
from pathlib import Path

import yaml
from rosgraph_msgs.msg import Clock

from harness import Probe
from tdec_msgs.msg import Action, EpisodeStats, TrainingStats
from tdec_policy.ros.graph_params import graph_parameters, node_key
from tdec_sim.ros.plumbing import STATE_QOS, STATS_QOS, TRAINING_QOS, fleet_remaps

ROBOTS = 2
FLEETS = {"fleet1": {"seed": 1, "length": 20}, "fleet2": {"seed": 2, "length": 25}}  # lengths tell them apart
EPISODES = 8


def fleet_params(tmp_path: Path, ns: str, seed: int, length: int) -> Path:
    """The params file `tdec graph --namespace ns --no-record` writes (namespaced node keys)."""
    args = Namespace(scenario="navigation", agents=ROBOTS, episodes=EPISODES, episode_length=length, algo="madpg_tdec",
                     seed=seed, out=tmp_path / ns, no_record=True, set=["learning_starts=64", "batch_size=32"],
                     resume=False, namespace=ns)
    params = graph_parameters(args)
    params[node_key(ns, "trainer")]["ros__parameters"].update(weights_period=0.2, stats_period=0.2)
    params[node_key(ns, "world")]["ros__parameters"]["max_trainer_lag"] = 20  # weights arrive within this short run
    path = tmp_path / f"{ns}.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def test_two_fleets_share_a_domain_and_each_learns_from_its_own_world_only(processes, ros_domain, tmp_path: Path):
    probe = Probe()
    try:
        stats = {ns: probe.collect(TrainingStats, f"/{ns}/trainer/stats", STATS_QOS) for ns in FLEETS}
        episodes = {ns: probe.collect(EpisodeStats, f"/{ns}/world/episode_stats", STATS_QOS) for ns in FLEETS}
        actions = {ns: probe.collect(Action, f"/{ns}/robot1/action", TRAINING_QOS) for ns in FLEETS}
        clocks = {name: probe.collect(Clock, name, STATE_QOS) for name in ("/clock", "/fleet1/clock", "/fleet2/clock")}
        ros_args = {ns: ["--ros-args", "--params-file", str(fleet_params(tmp_path, ns, **fleet)), *fleet_remaps(ns)]
                    for ns, fleet in FLEETS.items()}
        for ns in FLEETS:
            processes.ros2_run("tdec_policy", "trainer", *ros_args[ns], name=f"{ns}-trainer")
            for rid in range(1, ROBOTS + 1):
                processes.ros2_run("tdec_policy", "agent", "--id", str(rid), *ros_args[ns], name=f"{ns}-agent{rid}")
        probe.spin_until(lambda: all(probe.publishers_matched(f"/{ns}/robot1/action") for ns in FLEETS), 60,
                         "this probe to see robot 1's actions in both fleets")
        worlds = {ns: processes.ros2_run("tdec_sim", "world", *ros_args[ns], name=f"{ns}-world") for ns in FLEETS}

        nodes = set()
        probe.spin_until(lambda: nodes.update(probe.node.get_node_names_and_namespaces()) or all(
            (name, f"/{ns}{sub}") in nodes for ns in FLEETS
            for name, sub in (("world", ""), ("trainer", ""), ("agent", "/robot1"), ("agent", "/robot2"))),
            60, "every node in its fleet's namespace")
        for ns, world in worlds.items():
            probe.spin_until(lambda w=world: w.poll() is not None, 180, f"the world of {ns} to finish")
            assert world.returncode == 0, f"the world of {ns} failed"
        for ns, fleet in FLEETS.items():
            steps = EPISODES * fleet["length"]
            probe.spin_until(lambda ns=ns, steps=steps: bool(stats[ns]) and stats[ns][-1].transitions == steps, 60,
                             f"the trainer of {ns} to assemble its world's {steps} transitions")
            final = stats[ns][-1]
            assert (final.missing_transitions, final.misaligned_messages) == (0, 0), f"{ns}: foreign or lost data"
            assert final.updates == steps - 64 + 1 and final.weights_version > 0, f"{ns} must learn"
            assert [e.steps for e in episodes[ns]] == [fleet["length"]] * EPISODES
            assert [e.missing_actions for e in episodes[ns]] == [0] * EPISODES, f"{ns}: every robot acted every step"
            assert max(a.policy_version for a in actions[ns]) > 0, f"{ns}: agents act on their trainer's weights"
        topics = {name for name, _ in probe.node.get_topic_names_and_types()} - {"/rosout", "/parameter_events"}
        topics.discard("/clock")  # this probe's own subscription: nothing publishes there
        assert topics and all(t.startswith(("/fleet1/", "/fleet2/")) for t in topics), sorted(topics)
        assert probe.node.count_publishers("/clock") == 0 and clocks["/clock"] == [], "each fleet's clock is its own"
        assert clocks["/fleet1/clock"] and clocks["/fleet2/clock"]
    finally:
        probe.close()
