"""`tdec render` draws the episode `tdec eval` scores: same seed, same return, one frame per step."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tdec_policy.cli import main
from tdec_policy.core.render import trace_episode
from tdec_policy.core.rollout import evaluate
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_policy.core.train import load_run


@pytest.mark.cross_cpu
def test_render_traces_the_evaluated_episode_and_writes_one_frame_per_step(tmp_path: Path):
    run_dir = tmp_path / "run"
    assert main(["train", "--scenario", "navigation", "--algo", "madpg_tdec", "--episodes", "3", "--out",
                 str(run_dir), "--set", "max_steps=12", "--set", "learning_starts=16",
                 "--set", "batch_size=8", "--progress", "false", "--tensorboard", "false"]) == 0
    trace = trace_episode(run_dir, TEST_SEED_BASE)
    assert len(trace.snapshots) == 13 and len(trace.task_rewards) == 12
    run, _ = load_run(run_dir)
    scored = evaluate(run.eval_runner, 1, seed_base=TEST_SEED_BASE)
    assert np.isclose(float(np.sum(trace.task_rewards)), scored["mean_return"])
    gif = tmp_path / "episode.gif"
    assert main(["render", str(run_dir), "--out", str(gif)]) == 0
    assert Image.open(gif).n_frames == 13
