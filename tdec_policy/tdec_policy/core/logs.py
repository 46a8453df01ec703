"""A training run's logs: CSV files (appended on resume) and optional TensorBoard scalars.

``train.csv`` has one row per training episode, ``eval.csv`` one per evaluation; ``tb/`` holds the
same scalars for TensorBoard. Rows past the episode a run resumes from (written after its last
checkpoint by an interrupted invocation) are dropped when the files are reopened, so a resumed run's
CSVs hold every episode once.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from tdec_policy.core.algos.base import Learner
from tdec_policy.core.rollout import EpisodeResult


class Logger:
    """CSV files (appended on resume) and optional TensorBoard scalars."""

    def __init__(self, out_dir: Path, task_names: tuple[str, ...], tensorboard: bool,
                 after: int | None = None) -> None:
        self.out_dir = out_dir
        self.after = after  # rows of later episodes than this are dropped on opening (None: keep all)
        self.task_cols = [f"task_{name}" for name in task_names]
        self.train_file = self._open("train.csv", ["episode", "env_steps", "updates", "wall_time", "return",
                                                   *self.task_cols, "success", "steps", "loss",
                                                   "value_ratio"])
        self.eval_file = self._open("eval.csv", ["episode", "env_steps", "wall_time", "mean_return",
                                                 "std_return", *self.task_cols, "success_rate"])
        self.tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out_dir / "tb"))

    def _open(self, name: str, header: list[str]) -> tuple[Any, Any]:
        path = self.out_dir / name
        fresh = not path.exists() or path.stat().st_size == 0
        if not fresh and self.after is not None:
            with path.open(newline="") as f:
                rows = list(csv.reader(f))
            kept = [rows[0], *(r for r in rows[1:] if r and int(r[0]) <= self.after)]
            if len(kept) < len(rows):
                with path.open("w", newline="") as f:
                    csv.writer(f).writerows(kept)
        f = path.open("a", newline="")
        writer = csv.writer(f)
        if fresh:
            writer.writerow(header)
        return f, writer

    def train(self, episode: int, learner: Learner, wall: float, result: EpisodeResult) -> None:
        loss = next(iter(learner.last_metrics.values()), float("nan"))
        ratio = learner.last_metrics.get("value_ratio")
        success = "" if result.success is None else int(result.success)
        self.train_file[1].writerow([episode, learner.env_steps, learner.updates, f"{wall:.2f}",
                                     f"{result.holistic_return:.6g}", *(f"{x:.6g}" for x in result.task_returns),
                                     success, result.steps, f"{loss:.6g}",
                                     "" if ratio is None else f"{ratio:.4g}"])
        if self.tb is not None:
            self.tb.add_scalar("train/return", result.holistic_return, episode)
            for col, x in zip(self.task_cols, result.task_returns, strict=True):
                self.tb.add_scalar(f"train/{col}", x, episode)
            for key, value in learner.last_metrics.items():
                self.tb.add_scalar(f"loss/{key}", value, episode)

    def eval(self, episode: int, learner: Learner, wall: float, stats: dict[str, Any]) -> None:
        rate = "" if stats["success_rate"] is None else f"{stats['success_rate']:.4f}"
        self.eval_file[1].writerow([episode, learner.env_steps, f"{wall:.2f}", f"{stats['mean_return']:.6g}",
                                    f"{stats['std_return']:.6g}", *(f"{x:.6g}" for x in stats["task_returns"]), rate])
        self.eval_file[0].flush()
        self.train_file[0].flush()
        if self.tb is not None:
            self.tb.add_scalar("eval/return", stats["mean_return"], episode)
            for col, x in zip(self.task_cols, stats["task_returns"], strict=True):
                self.tb.add_scalar(f"eval/{col}", x, episode)
            if stats["success_rate"] is not None:
                self.tb.add_scalar("eval/success_rate", stats["success_rate"], episode)

    def close(self) -> None:
        self.train_file[0].close()
        self.eval_file[0].close()
        if self.tb is not None:
            self.tb.close()
