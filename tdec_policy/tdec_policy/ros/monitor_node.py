"""The `tdec graph` monitor: follows the world's EpisodeStats and the trainer's TrainingStats into CSV files.

It runs inside the `tdec graph` process, in a ROS context of its own (so that process's signal
handling stays its own), and writes ``episodes.csv`` (one row per episode) and ``training.csv``
(one row per TrainingStats message). With several fleets it follows each fleet's
``<fleet>/world/episode_stats`` (``episodes.csv`` then ends in a ``fleet`` column, rows in order of
arrival), the trainer's sums on ``trainer/stats`` and each fleet's ``<fleet>/trainer/stats``.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from tdec_msgs.msg import EpisodeStats, TrainingStats
from tdec_sim.ros.plumbing import EPISODE_STATS, STATS_QOS, TRAINER_STATS, use_dds_profile


class Monitor:
    """Follows /world/episode_stats and /trainer/stats from this process, into CSV files."""

    def __init__(self, out: Path, namespace: str = "", fleets: list[str] = ("",)) -> None:
        self.context = Context()
        use_dds_profile()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("graph_monitor", namespace="/" + namespace.strip("/"), context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.episodes: list = []
        self.training = None
        self.fleet_training: dict[str, object] = {}  # with several fleets: each fleet's latest TrainingStats
        self.several = list(fleets) != [""]
        self._episodes_csv = open(out / "episodes.csv", "w", newline="")  # noqa: SIM115
        self._training_csv = open(out / "training.csv", "w", newline="")  # noqa: SIM115
        self._episode_writer: csv.writer | None = None
        self._training_writer = csv.writer(self._training_csv)
        self._training_writer.writerow(["wall_time", "updates", "transitions", "buffer_size", "update_to_data",
                                        "missing_transitions", "misaligned_messages", "actor_loss",
                                        "weights_version"])
        self.started = time.monotonic()
        for fleet in fleets:
            self.node.create_subscription(EpisodeStats, f"{fleet}/{EPISODE_STATS}" if fleet else EPISODE_STATS,
                                          lambda msg, f=fleet: self._on_episode(msg, f), STATS_QOS)
            if self.several:
                self.node.create_subscription(TrainingStats, f"{fleet}/{TRAINER_STATS}",
                                              lambda msg, f=fleet: self.fleet_training.__setitem__(f, msg), STATS_QOS)
        self.node.create_subscription(TrainingStats, TRAINER_STATS, self._on_training, STATS_QOS)

    def _on_episode(self, msg, fleet: str = "") -> None:
        fleet_column = ["fleet"] if self.several else []
        if self._episode_writer is None:
            self._episode_writer = csv.writer(self._episodes_csv)
            self._episode_writer.writerow(["episode", "steps", "holistic_return", *msg.task_names, "success",
                                           "collisions", "missing_actions", "rejected_actions", *fleet_column])
        self._episode_writer.writerow([msg.episode, msg.steps, msg.holistic_return, *msg.task_returns,
                                       int(msg.success), msg.collisions, msg.missing_actions, msg.rejected_actions,
                                       *([fleet] if fleet_column else [])])
        self._episodes_csv.flush()
        self.episodes.append(msg)

    def _on_training(self, msg) -> None:
        self.training = msg
        self._training_writer.writerow([round(time.monotonic() - self.started, 2), msg.updates, msg.transitions,
                                        msg.buffer_size, round(msg.update_to_data, 4), msg.missing_transitions,
                                        msg.misaligned_messages, msg.actor_loss, msg.weights_version])
        self._training_csv.flush()

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05, deadline - time.monotonic())))

    def close(self) -> None:
        self._episodes_csv.close()
        self._training_csv.close()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
