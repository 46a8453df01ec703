"""use_sim_time: the world is the clock (refuses to follow one); every other node follows it.

Stamps follow simulated time, while status lines, statistics and the recorder's discovery stay on
wall time, so they go on without a /clock (before the world starts, or while it is paused).
"""

from __future__ import annotations

from pathlib import Path

from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rosbags.rosbag2 import Reader

from harness import Probe
from tdec_msgs.msg import EpisodeStats, TrainingStats
from tdec_sim.ros.plumbing import STATS_QOS

SIM_TIME = ["-p", "use_sim_time:=true"]


def stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_every_node_but_the_world_runs_on_sim_time_and_the_world_refuses_it(processes, ros_domain, tmp_path: Path):
    probe = Probe()
    try:
        stats = probe.collect(TrainingStats, "/trainer/stats", STATS_QOS)
        episodes = probe.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
        processes.ros2_run("tdec_policy", "trainer", "--ros-args", *SIM_TIME, "-p", "num_agents:=2",
                                     "-p", "stats_period:=0.3", "-p", "learning_starts:=32", "-p", "batch_size:=16")
        agents = [processes.ros2_run("tdec_policy", "agent", "--id", str(rid), "--ros-args", *SIM_TIME,
                                     "-p", "num_agents:=2", "-p", "status_period:=0.5", name=f"agent{rid}")
                  for rid in (1, 2)]
        recorder = processes.ros2_run("tdec_policy", "record", "--ros-args", *SIM_TIME,
                                      "-p", f"output:={tmp_path / 'bag'}", name="recorder")
        # No /clock yet: wall-time timers still run, and sim time reads 0.
        probe.spin_until(lambda: len(stats) >= 2, 60, "trainer statistics before any /clock")
        assert stamp(stats[-1]) == 0.0, "the trainer stamps in sim time, which has not started"
        probe.spin_until(lambda: all("peers last acted" in processes.log_of(a) for a in agents), 30,
                         "the agents' status lines before any /clock")
        probe.spin_until(lambda: "subscribed to /trainer/stats" in processes.log_of(recorder), 30,
                         "the recorder to discover topics before any /clock")

        world = processes.ros2_run("tdec_sim", "world", "--ros-args", *SIM_TIME, "-p", "num_agents:=2",
                                   "-p", "episode_length:=20", "-p", "max_episodes:=3", "-p", "action_timeout:=0.5",
                                   "-p", "min_observation_subscribers:=3", "-p", "min_reward_subscribers:=2",
                                   "-p", "min_stats_subscribers:=2")
        set_params = probe.node.create_client(SetParameters, "/world/set_parameters")
        probe.spin_until(set_params.service_is_ready, 30, "the world's parameter service")
        future = set_params.call_async(SetParameters.Request(
            parameters=[Parameter("use_sim_time", Parameter.Type.BOOL, True).to_parameter_msg()]))
        probe.spin_until(future.done, 10, "the answer to `ros2 param set /world use_sim_time true`")
        refused = future.result().results[0]
        assert not refused.successful and "/clock source" in refused.reason
        probe.spin_until(lambda: world.poll() is not None, 90, "the world to run its 3 episodes")
        assert world.returncode == 0 and len(episodes) == 3, "the world steps although started with use_sim_time"
        assert "use_sim_time:=true ignored: the world is the /clock source" in processes.log_of(world)

        end = stamp(episodes[-1])  # 60 steps of 0.1 s
        assert end == 6.0
        probe.spin_until(lambda: bool(stats) and stamp(stats[-1]) > 0.0 and stats[-1].transitions == 60, 60,
                         "trainer statistics stamped in sim time")
        assert stamp(stats[-1]) <= end, "trainer stamps are simulated time, not wall time"
        assert processes.stop(recorder) == 0
        with Reader(tmp_path / "bag") as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/robot1/reward"] == 60 and counts["/clock"] > 0
    finally:
        probe.close()
