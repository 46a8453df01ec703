"""The learning graph over real DDS: world, agents, trainer (and recorder) as separate OS processes."""

from __future__ import annotations

import shutil
import signal
import time
from pathlib import Path

import pytest
import torch
from rosbags.rosbag2 import Reader

from harness import Probe
from tdec_msgs.msg import Action, EpisodeStats, TrainingStats
from tdec_sim.ros.plumbing import STATS_QOS, TRAINING_QOS

ROBOTS = 2
FAST_TRAINER = ["learning_starts:=64", "batch_size:=32", "weights_period:=0.2", "stats_period:=0.2"]


def ros_params(*assignments: str) -> list[str]:
    args = ["--ros-args"]
    for a in assignments:
        args += ["-p", a]
    return args


def start_world(processes, *extra: str, observers: int = 2, reward_observers: int = 1):
    return processes.ros2_run("tdec_sim", "world", *ros_params(
        "scenario:=navigation", f"num_agents:={ROBOTS}", "mode:=lockstep",
        f"min_observation_subscribers:={observers}", f"min_reward_subscribers:={reward_observers}", *extra))


def start_agent(processes, rid: int, *extra: str):
    return processes.ros2_run("tdec_policy", "agent", "--id", str(rid), *ros_params(
        f"num_agents:={ROBOTS}", "explore:=true", *extra), name=f"agent{rid}")


def start_trainer(processes, *extra: str):
    return processes.ros2_run("tdec_policy", "trainer", *ros_params(
        "scenario:=navigation", f"num_agents:={ROBOTS}", *FAST_TRAINER, *extra))


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    p.stats = p.collect(TrainingStats, "/trainer/stats", STATS_QOS)
    p.episodes = p.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
    p.actions = {rid: p.collect(Action, f"/robot{rid}/action", TRAINING_QOS) for rid in range(1, ROBOTS + 1)}
    yield p
    p.close()


def test_lockstep_training_loses_no_transition_and_the_bag_holds_every_step(
        processes, probe, tmp_path: Path):
    episodes, length = 8, 25
    steps = episodes * length
    bag = tmp_path / "bag"
    processes.ros2_run("tdec_policy", "record", *ros_params(f"output:={bag}"), name="recorder")
    trainer = start_trainer(processes)
    for rid in range(1, ROBOTS + 1):  # the run takes under a second: each action's 5 observers are matched first
        start_agent(processes, rid, "min_action_subscribers:=5")  # world, trainer, recorder, peer and this probe
    world = start_world(processes, f"episode_length:={length}", f"max_episodes:={episodes}",
                        "min_stats_subscribers:=2", observers=3, reward_observers=2)  # stats: probe and recorder
    probe.spin_until(lambda: world.poll() is not None, 120, "the world to finish its episodes")
    assert world.returncode == 0
    probe.spin_until(lambda: bool(probe.stats) and probe.stats[-1].transitions == steps, 60,
                     f"the trainer to assemble all {steps} transitions")
    final = probe.stats[-1]
    assert (final.missing_transitions, final.misaligned_messages) == (0, 0)
    assert final.updates == steps - 64 + 1, "update-to-data 1 after learning_starts"
    assert final.update_to_data == pytest.approx(final.updates / steps)
    assert len(final.critic_losses) == ROBOTS, "madpg_tdec reports one critic loss per sub-task (M = N)"
    assert [e.missing_actions for e in probe.episodes] == [0] * episodes
    for rid, actions in probe.actions.items():
        assert [(a.episode, a.step) for a in actions] == [(e, t) for e in range(episodes) for t in range(length)], \
            f"robot {rid} must act exactly once per step"
    assert processes.stop(trainer) == 0
    recorder = next(p for name, p, _ in processes.procs if name == "recorder")
    assert processes.stop(recorder) == 0
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    for rid in range(1, ROBOTS + 1):
        assert counts[f"/robot{rid}/reward"] == steps
        assert counts[f"/robot{rid}/action"] == steps
        assert counts[f"/robot{rid}/observation"] == steps + episodes  # each episode also has s_T
    assert counts["/world/episode_stats"] == episodes


def test_weights_reach_the_agents_and_a_killed_agent_does_not_stop_the_world(processes, probe):
    start_trainer(processes)
    agents = {rid: start_agent(processes, rid) for rid in range(1, ROBOTS + 1)}
    start_world(processes, "action_timeout:=0.2", "episode_length:=20")
    probe.spin_until(lambda: all(a and a[-1].policy_version > 0 for a in probe.actions.values()), 90,
                     "both agents to act with trained weights")
    processes.stop(agents[2], signal.SIGKILL)
    # Statistics still queued from before the kill may arrive first: wait for a whole episode without robot 2.
    probe.spin_until(lambda: bool(probe.episodes) and probe.episodes[-1].missing_actions == 20, 60,
                     "an episode in which the silent robot is zero-filled at every one of its 20 steps")
    silent_episode = probe.episodes[-1].episode
    latest = probe.stats[-1].weights_version
    start_agent(processes, 2)
    probe.spin_until(lambda: any(a.episode > silent_episode for a in probe.actions[2]), 60,
                     "the restarted agent to act")
    first = next(a for a in probe.actions[2] if a.episode > silent_episode)
    assert first.policy_version >= latest, "a restarted agent must start from the latest weights"


def test_a_killed_trainer_resumes_from_its_checkpoint(processes, probe, tmp_path: Path):
    ckpt = tmp_path / "ckpt"
    trainer = start_trainer(processes, f"checkpoint_dir:={ckpt}", "checkpoint_period:=0.5")
    for rid in range(1, ROBOTS + 1):
        start_agent(processes, rid)
    start_world(processes, "action_timeout:=0.5", "episode_length:=20")
    probe.spin_until(lambda: bool(probe.stats) and probe.stats[-1].updates > 100, 90, "100 updates")
    past_100 = time.time()  # a checkpoint written after this moment holds more than 100 updates
    probe.spin_until(lambda: (ckpt / "checkpoint.pt").exists() and (ckpt / "checkpoint.pt").stat().st_mtime > past_100,
                     60, "a checkpoint written after 100 updates")
    processes.stop(trainer, signal.SIGKILL)
    killed_at = time.time()  # statistics stamped later come from the restarted trainer, not a queue of the old one
    restarted = start_trainer(processes, f"checkpoint_dir:={ckpt}", "checkpoint_period:=0.5")
    probe.spin_until(lambda: any(stamp_seconds(s) > killed_at for s in probe.stats), 60,
                     "statistics of the restarted trainer")
    first = next(s for s in probe.stats if stamp_seconds(s) > killed_at)
    assert first.updates >= 100, "the restarted trainer must continue its update count"
    # Restarted within the killed one's DDS lease: the world must not wait for the dead trainer's count.
    probe.spin_until(lambda: any(stamp_seconds(s) > killed_at and s.transitions >= 100 for s in probe.stats), 60,
                     "the restarted trainer to receive 100 new transitions")
    probe.spin_until(lambda: "resumed from" in processes.log_of(restarted), 10, "the trainer to log its resume")


def test_an_on_policy_trainer_resumed_from_an_older_checkpoint_numbers_its_weights_past_the_agents(
        processes, probe, tmp_path: Path):
    """A crash between checkpoints leaves the agents with newer weights than the checkpoint's. An on-policy trainer
    that kept its numbering would drop every transition as "not its policy" and never learn again."""
    ckpt, older = tmp_path / "ckpt", tmp_path / "older"
    on_policy = ros_params("scenario:=navigation", f"num_agents:={ROBOTS}", "algo:=mappo_tdec",
                           "ppo_rollout_steps:=40", "weights_period:=0.2", "stats_period:=0.2",
                           f"checkpoint_dir:={ckpt}", "checkpoint_period:=0")
    trainer = processes.ros2_run("tdec_policy", "trainer", *on_policy)
    for rid in range(1, ROBOTS + 1):
        start_agent(processes, rid)
    start_world(processes, "action_timeout:=0.5", "episode_length:=20")
    probe.spin_until(lambda: bool(probe.stats) and probe.stats[-1].updates >= 2, 90, "2 on-policy updates")
    assert processes.stop(trainer) == 0  # a clean stop writes the checkpoint
    shutil.copytree(ckpt, older)
    saved = torch.load(older / "checkpoint.pt", weights_only=False)["learner"]["counters"]["updates"]
    trainer = processes.ros2_run("tdec_policy", "trainer", *on_policy, name="trainer2")
    probe.spin_until(lambda: probe.stats[-1].updates >= saved + 3, 90, "the resumed trainer's 3 more updates")
    processes.stop(trainer, signal.SIGKILL)  # the agents now hold weights newer than the older checkpoint
    newest = max(a.policy_version for a in probe.actions[1])
    shutil.rmtree(ckpt)
    shutil.copytree(older, ckpt)
    killed_at = time.time()
    restarted = processes.ros2_run("tdec_policy", "trainer", *on_policy, name="trainer3")
    probe.spin_until(lambda: any(stamp_seconds(s) > killed_at and s.updates >= saved + 2 for s in probe.stats), 90,
                     f"the trainer resumed at {saved} updates to learn again beside agents at v{newest}")
    assert "newer than this trainer's" in processes.log_of(restarted)
    assert max(a.policy_version for a in probe.actions[1]) > newest, "the agents took its weights"


def stamp_seconds(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
