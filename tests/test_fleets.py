"""Two fleets on one ROS domain, each in its namespace: each with its trainer, or one trainer learning from both."""

from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
from argparse import Namespace
from pathlib import Path

import yaml
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock

from harness import Probe
from tdec_msgs.msg import Action, ActorWeights, EpisodeStats, TrainingStats
from tdec_policy.core.algos import algo_info
from tdec_policy.ros.graph_params import graph_parameters, node_key
from tdec_policy.ros.launching import executable_path
from tdec_sim.ros.plumbing import STATE_QOS, STATS_QOS, TRAINING_QOS, WEIGHTS_QOS, fleet_remaps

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


# -- several fleets, one trainer (`trainer -p fleets:=[fleet1, fleet2]`, `tdec graph --fleets 2`) ---------------

SHARED = {"fleet1": {"length": 20}, "fleet2": {"length": 25}}  # lengths tell the fleets' data apart
LEARNING_STARTS = 64
TRAINER_LAG = 20  # each world's max_trainer_lag: weights arrive within these short runs


ON_POLICY_SETTINGS = {"ppo_rollout_steps": 60}  # shares of 30 steps per fleet


def shared_trainer_params(tmp_path: Path, episodes: dict[str, int], unwatched: tuple[str, ...] = (),
                          algo: str = "madpg_tdec") -> Path:
    """The params file of `tdec graph --fleets 2 --no-record --algo ALGO` (one trainer, fleet<k>'s world and
    agents), with each fleet's episode count and length from ``episodes`` and SHARED; the worlds of
    ``unwatched`` fleets do not wait for a follower of their episode stats."""
    settings = ON_POLICY_SETTINGS if algo_info(algo).on_policy else {"learning_starts": LEARNING_STARTS,
                                                                        "batch_size": 32}
    args = Namespace(scenario="navigation", agents=ROBOTS, episodes=1, episode_length=20, algo=algo, seed=1,
                     out=tmp_path, no_record=True, set=[f"{k}={v}" for k, v in settings.items()],
                     resume=False, namespace="", fleets=2)
    params = graph_parameters(args)
    trainer = params[node_key("", "trainer")]["ros__parameters"]
    assert trainer["fleets"] == list(SHARED)
    trainer.update(weights_period=0.2, stats_period=0.2, episodes=sum(episodes.values()))
    for ns, count in episodes.items():
        world = params[node_key(ns, "world")]["ros__parameters"]
        world.update(max_episodes=count, episode_length=SHARED[ns]["length"], max_trainer_lag=TRAINER_LAG)
        if ns in unwatched:
            world["min_stats_subscribers"] = 0
    path = tmp_path / "fleets.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


class SharedTrainerGraph:
    """One trainer in the root namespace, and in /fleet1 and /fleet2 a world with its agents, watched by a probe.

    ``launchers`` starts a fleet's processes another way (``launch(argv, name)``): on another machine, say.
    The fleets in ``late`` start only when the test calls :meth:`start_fleet`.
    """

    def __init__(self, processes, tmp_path: Path, episodes: dict[str, int], launchers: dict | None = None,
                 late: tuple[str, ...] = (), algo: str = "madpg_tdec") -> None:
        """``launchers``' fleets' worlds do not wait for this probe to follow their episodes (it may not reach them)."""
        self.probe = probe = Probe()
        self.total = probe.collect(TrainingStats, "/trainer/stats", STATS_QOS)
        self.stats = {ns: probe.collect(TrainingStats, f"/{ns}/trainer/stats", STATS_QOS) for ns in SHARED}
        self.episodes = {ns: probe.collect(EpisodeStats, f"/{ns}/world/episode_stats", STATS_QOS) for ns in SHARED}
        self.actions = {ns: probe.collect(Action, f"/{ns}/robot1/action", TRAINING_QOS) for ns in SHARED}
        self.weights = {ns: probe.collect(ActorWeights, f"/{ns}/robot1/actor_weights", WEIGHTS_QOS) for ns in SHARED}
        self.params = shared_trainer_params(tmp_path, episodes, unwatched=tuple(launchers or ()), algo=algo)
        self.trainer = processes.ros2_run("tdec_policy", "trainer", "--ros-args", "--params-file", str(self.params))
        self.launch = {ns: (launchers or {}).get(ns, processes.start) for ns in SHARED}
        self.worlds: dict = {}
        for ns in SHARED:
            if ns not in late:
                self.start_fleet(ns)

    def start_fleet(self, ns: str) -> None:
        """Fleet ``ns``'s agents, then (once this probe sees robot 1's actions) its world."""
        self.start_agents(ns)
        self.probe.spin_until(lambda: self.probe.publishers_matched(f"/{ns}/robot1/action") > 0, 60,
                              f"this probe to see robot 1's actions in {ns}")
        self.start_world(ns)

    def _ros_args(self, ns: str) -> list[str]:
        return ["--ros-args", "--params-file", str(self.params), *fleet_remaps(ns)]

    def start_agents(self, ns: str) -> None:
        for rid in range(1, ROBOTS + 1):
            self.launch[ns]([str(executable_path("tdec_policy", "agent")), "--id", str(rid), *self._ros_args(ns)],
                            f"{ns}-agent{rid}")

    def start_world(self, ns: str) -> None:
        self.worlds[ns] = self.launch[ns]([str(executable_path("tdec_sim", "world")), *self._ros_args(ns)],
                                          f"{ns}-world")

    def learned(self, ns: str) -> int:
        """Transitions of fleet ``ns`` the trainer has learned from, by its latest stats."""
        return self.stats[ns][-1].transitions if self.stats[ns] else 0

    def spin_until(self, condition, timeout: float, what: str) -> None:
        self.probe.spin_until(condition, timeout, what)


def test_one_trainer_learns_from_two_fleets_in_one_replay_and_sends_both_its_weights(processes, ros_domain,
                                                                                      tmp_path: Path):
    episodes = {"fleet1": 6, "fleet2": 6}
    graph = SharedTrainerGraph(processes, tmp_path, episodes)
    try:
        steps = {ns: episodes[ns] * SHARED[ns]["length"] for ns in SHARED}
        for ns, world in graph.worlds.items():
            graph.spin_until(lambda w=world: w.poll() is not None, 240, f"the world of {ns} to finish")
            assert world.returncode == 0, f"the world of {ns} failed"
        graph.spin_until(lambda: all(graph.learned(ns) == steps[ns] for ns in SHARED), 120,
                         f"the trainer to assemble each fleet's transitions {steps}")
        total = sum(steps.values())
        graph.spin_until(lambda: bool(graph.total) and graph.total[-1].transitions == total, 60,
                         "the trainer's sums on /trainer/stats")
        for ns in SHARED:
            final = graph.stats[ns][-1]
            assert (final.missing_transitions, final.misaligned_messages) == (0, 0), f"{ns}: lost or foreign data"
            assert [e.steps for e in graph.episodes[ns]] == [SHARED[ns]["length"]] * episodes[ns]
        # Agents act only once they hold weights, so each world's steps prove its agents got this trainer's.
        last = graph.total[-1]
        assert (last.missing_transitions, last.misaligned_messages) == (0, 0)
        assert last.buffer_size == total, "one replay holds both fleets' transitions"
        assert last.updates == total - LEARNING_STARTS + 1, "every transition of either fleet was learned from"
        graph.spin_until(lambda: all(graph.weights[ns] and graph.weights[ns][-1].version == last.weights_version
                                     for ns in SHARED), 60, "both fleets to receive the newest weights")
        one, two = (graph.weights[ns][-1] for ns in SHARED)
        assert [bytes(t.data) for t in one.tensors] == [bytes(t.data) for t in two.tensors], "the same actor"
        assert graph.trainer.poll() is None
    finally:
        graph.probe.close()


def test_a_fleet_that_stalls_then_dies_costs_only_its_own_transitions(processes, ros_domain, tmp_path: Path):
    """fleet1's world is SIGSTOPped, then SIGKILLed; fleet2 goes on being learned from, to its last step."""
    episodes = {"fleet1": 1000, "fleet2": 40}
    graph = SharedTrainerGraph(processes, tmp_path, episodes)
    try:
        length2 = SHARED["fleet2"]["length"]
        graph.spin_until(lambda: graph.learned("fleet1") > 0 and graph.learned("fleet2") > 0, 120,
                         "the trainer to learn from both fleets")
        stalled = graph.worlds["fleet1"]
        os.kill(stalled.pid, signal.SIGSTOP)
        try:
            at_stall = graph.learned("fleet2")
            assert at_stall < episodes["fleet2"] * length2, "fleet2 finished before fleet1 could stall"
            graph.spin_until(lambda: graph.learned("fleet2") >= at_stall + 2 * length2, 120,
                             "fleet2 to be learned from while fleet1 is stalled")
        finally:
            os.kill(stalled.pid, signal.SIGKILL)
        stalled.wait()
        # What fleet1's world sent before it died may still wait in the trainer's queues (a loaded machine holds a
        # backlog): the trainer takes messages in arrival order, so once it has learned fleet2's steps taken
        # after the death, fleet1's count is final.
        after_death = min(graph.learned("fleet2") + 2 * length2, episodes["fleet2"] * length2)
        graph.spin_until(lambda: graph.learned("fleet2") >= after_death, 120, "fleet2's steps from after the death")
        at_death = graph.learned("fleet1")
        world2 = graph.worlds["fleet2"]
        graph.spin_until(lambda: world2.poll() is not None, 240, "fleet2's world to finish")
        assert world2.returncode == 0
        steps2 = episodes["fleet2"] * length2
        graph.spin_until(lambda: graph.learned("fleet2") == steps2, 120, f"every one of fleet2's {steps2} steps")
        fleet1, fleet2 = graph.stats["fleet1"][-1], graph.stats["fleet2"][-1]
        assert (fleet2.missing_transitions, fleet2.misaligned_messages) == (0, 0), "fleet2 lost nothing"
        assert fleet1.transitions > 0 and fleet1.misaligned_messages == 0, "fleet1 keeps what it gave"
        assert fleet1.transitions == at_death, "nothing of fleet1 after its world died"
        graph.spin_until(lambda: graph.total[-1].transitions == fleet1.transitions + steps2, 30,
                         "the sums to be the two fleets' counts")
        assert graph.trainer.poll() is None, "the trainer goes on"
        assert processes.stop(graph.trainer) == 0
        log = processes.log_of(graph.trainer)
        assert f"fleet fleet2: {steps2} transitions, 0 missing, 0 misaligned" in log
        assert f"fleet fleet1: {fleet1.transitions} transitions" in log
    finally:
        graph.probe.close()


def test_an_on_policy_trainer_updates_without_a_stopped_fleet_and_takes_it_back_when_it_resumes(
        processes, ros_domain, tmp_path: Path):
    """mappo_tdec waits for every fleet's share of the rollout, but not for a stopped world: after share_timeout
    it updates on what came, counts each such update against the stopped fleet (its TrainingStats'
    short_updates) and says so, and the world, continued, is granted shares again."""
    graph = SharedTrainerGraph(processes, tmp_path, {"fleet1": 1000, "fleet2": 1000}, algo="mappo_tdec")
    try:
        def updates() -> int:
            return graph.total[-1].updates if graph.total else 0

        def short(ns: str) -> int:
            return graph.stats[ns][-1].short_updates if graph.stats[ns] else 0

        graph.spin_until(lambda: updates() >= 2 and graph.learned("fleet1") > 0, 120, "2 updates on both fleets")
        stopped = graph.worlds["fleet1"]
        os.kill(stopped.pid, signal.SIGSTOP)
        try:
            short_at_stop, learned2 = {ns: short(ns) for ns in SHARED}, graph.learned("fleet2")
            graph.spin_until(lambda: short("fleet1") >= short_at_stop["fleet1"] + 2, 120,
                             "2 updates without the stopped fleet1's share, as the trainer counts them")
            assert graph.learned("fleet2") > learned2, "fleet2 goes on"
            assert short("fleet2") - short_at_stop["fleet2"] < short("fleet1") - short_at_stop["fleet1"], \
                "the stopped fleet, not the running one, was updated without"
            frozen = graph.learned("fleet1")
        finally:
            os.kill(stopped.pid, signal.SIGCONT)
        graph.spin_until(lambda: graph.learned("fleet1") >= frozen + 60, 60, "fleet1, continued, to be learned from")
        assert processes.stop(graph.trainer) == 0
        log = processes.log_of(graph.trainer)
        assert re.search(r"fleet fleet1: .*?, (\d+) updates without the rest of its share", log), \
            "the trainer reports fleet1's short updates when it stops"
        assert "fleet fleet1: updating without the last" in log, "it says so (at most once per 10 s per fleet)"
    finally:
        graph.probe.close()


def test_tdec_graph_with_two_fleets_runs_one_trainer_and_records_both(tmp_path: Path):
    out, episodes, length = tmp_path / "run", 3, 20
    command = [str(executable_path("tdec_policy", "tdec")), "graph", "--agents", str(ROBOTS), "--episodes",
               str(episodes), "--episode-length", str(length), "--fleets", "2", "--out", str(out),
               "--set", f"learning_starts={LEARNING_STARTS}", "--set", "batch_size=32"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    steps = episodes * length
    assert f"trainer: {2 * steps - LEARNING_STARTS + 1} updates on {2 * steps} transitions" in result.stdout
    for ns in SHARED:
        assert f"  {ns}: {steps} transitions, 0 missing, 0 misaligned" in result.stdout
    params = yaml.safe_load((out / "params.yaml").read_text())
    assert params["trainer"]["ros__parameters"]["fleets"] == list(SHARED)
    assert [params[f"/{ns}/world"]["ros__parameters"]["seed"] for ns in SHARED] == [1, 2], "distinct seeds"
    assert {f"/{ns}/robot{r}/agent" for ns in SHARED for r in (1, 2)} <= set(params)
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["fleet"] for r in rows) == ["fleet1"] * episodes + ["fleet2"] * episodes
    with Reader(out / "bag") as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/fleet1/robot1/reward"] == counts["/fleet2/robot2/action"] == steps
    assert (out / "checkpoints" / "checkpoint.pt").is_file()


def test_two_fleets_train_the_on_policy_learner_only_on_its_current_policy(tmp_path: Path):
    """mappo_tdec from two fleets: each update learns from both fleets' granted shares, the worlds hold
    while it runs (so few steps are wasted off-policy), and both fleets get each new policy."""
    out, episodes, length, rollout = tmp_path / "run", 8, 20, 60
    command = [str(executable_path("tdec_policy", "tdec")), "graph", "--algo", "mappo_tdec", "--agents", str(ROBOTS),
               "--episodes", str(episodes), "--episode-length", str(length), "--fleets", "2", "--no-record",
               "--out", str(out), "--set", f"ppo_rollout_steps={rollout}"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    steps = episodes * length
    total = re.search(r"trainer: (\d+) updates on (\d+) transitions .*?0 missing, 0 misaligned"
                      r"(?:, (\d+) not taken by the current policy)?.*weights v(\d+)", result.stdout)
    assert total, result.stdout[-2000:]
    updates, transitions, dropped, version = (int(total.group(i) or 0) for i in (1, 2, 3, 4))
    share = rollout // 2
    assert transitions == 2 * steps and version == updates
    # One update per share of each fleet; more when a fleet that is late to start (or finishes first) is not
    # waited for (share_timeout), each fleet's 160 steps then making at most 6 shares of its own.
    assert steps // share <= updates <= 2 * (steps // share + 1), f"{updates} updates on shares of {share} steps"
    # A share that ends within an episode wastes its last step (its transition needs the next step, after the
    # update); a late weights message may waste a few more. Without the grants it was 30-50 %.
    assert dropped <= 0.1 * transitions, f"{dropped} of {transitions} transitions were taken off-policy"
    for ns in SHARED:
        assert re.search(rf"  {ns}: {steps} transitions, 0 missing, 0 misaligned(, \d+ dropped \(on-policy\))?, "
                         rf"weights v{updates}\b", result.stdout), f"{ns} must get the newest policy"
