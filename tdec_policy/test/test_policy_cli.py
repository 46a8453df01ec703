"""The tdec CLI: train (several seeds, user env) -> eval (JSON last line) -> plot; bench functions."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tdec_policy.cli import main
from tdec_policy.core import bench
from tdec_policy.core.checkpoint import load_checkpoint

FAST = ["--eval-interval", "2", "--eval-episodes", "2", "--learning-starts", "50", "--batch-size", "16",
        "--progress", "false", "--tensorboard", "false"]


def test_train_eval_plot_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    assert main(["train", "--scenario", "navigation", "--num-agents", "2", "--algo", "madpg_tdec",
                 "--episodes", "4", "--seeds", "1-2", "--out", str(out), "--max-steps", "20", *FAST]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["seed_1", "seed_2"]
    capsys.readouterr()
    assert main(["eval", str(out / "seed_1"), "--episodes", "3"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    assert {"success_rate", "mean_return", "task_returns", "episodes", "scenario", "algo"} <= result.keys()
    assert result["scenario"] == "navigation" and result["algo"] == "madpg_tdec" and result["episodes"] == 3
    assert len(result["task_returns"]) == 2 and 0.0 <= result["success_rate"] <= 1.0
    assert abs(sum(result["task_returns"]) - result["mean_return"]) < 1e-6
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["seeds"] == [1, 2]
    png = tmp_path / "curves.png"
    assert main(["plot", str(out), "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    from tdec_policy.core.plotting import curves

    # the same algorithm from two folders, told apart by --labels
    assert set(curves([out / "seed_1", out / "seed_2"], ["one", "two"])) == {"one", "two"}
    assert set(curves([out / "seed_1", out / "seed_2"])) == {"madpg_tdec"}
    assert main(["plot", str(out / "seed_1"), str(out / "seed_2"), "--labels", "one,two", "--out", str(png)]) == 0
    capsys.readouterr()
    assert main(["plot", str(out / "seed_1"), str(out / "seed_2"), "--labels", "one", "--out", str(png)]) == 2
    assert "--labels names 1 curves for 2" in capsys.readouterr().err


def test_user_env_without_reward_vector_trains_with_one_task(tmp_path: Path) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    try:
        assert main(["train", "--env", "policy_tiny_env:make", "--algo", "madpg_tdec", "--episodes", "3",
                     "--out", str(tmp_path), *FAST]) == 0
    finally:
        sys.path.remove(str(Path(__file__).parent))
    meta = load_checkpoint(tmp_path)["meta"]
    assert meta["spec"]["num_tasks"] == 1 and meta["spec"]["reward_vector"] is False
    assert meta["task_names"] == ["holistic"] and meta["spec"]["max_steps"] == 15


def test_console_script_eval_prints_json_last_line(tmp_path: Path) -> None:
    main(["train", "--scenario", "treasure_hunt", "--algo", "maq_tdec", "--set", "tabular=true",
          "--episodes", "3", "--out", str(tmp_path), *FAST])
    proc = subprocess.run([sys.executable, "-m", "tdec_policy.cli", "eval", str(tmp_path), "--episodes", "4"],
                          capture_output=True, text=True, check=True, timeout=120)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["scenario"] == "treasure_hunt" and result["algo"] == "maq_tdec" and result["episodes"] == 4


def test_bench_functions_return_numbers() -> None:
    updates = bench.update_times(sizes=(2,), iters=20)
    row = updates["rows"][0]
    assert row["madpg_tdec_ms"] > 0 and row["madpg_ms"] > 0 and row["ratio"] == pytest.approx(
        row["madpg_tdec_ms"] / row["madpg_ms"])
    training = bench.training_throughput(num_agents=2, episodes=1)
    assert training["steps_per_s"] > 0 and training["paper_b_minutes"] > 0
    assert "projected" in bench.format_results({"updates": updates, "training": training})


def test_bench_command_offers_the_ros_free_and_the_graph_benchmarks_together(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--only", "nope"]) == 2
    assert re.search(r"unknown benchmark\(s\) \['nope'\]; choose from .*'updates'.*'soak'", capsys.readouterr().err)


def test_plot_keeps_the_success_rate_band_within_0_and_1(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two runs at 0 and 1 success: the 95 % band of the mean (0.5 +- 1.39) is drawn clipped to [0, 1]."""
    import matplotlib.axes

    from tdec_policy.core.plotting import plot

    for seed, success in ((1, 0.0), (2, 1.0)):
        run = tmp_path / "algo" / f"seed_{seed}"
        run.mkdir(parents=True)
        rows = [f"{e},{e * 50},1.0,{-100.0 - seed},1.0,{-100.0 - seed},{success}" for e in (100, 200, 300)]
        (run / "eval.csv").write_text("episode,env_steps,wall_time,mean_return,std_return,task_a,success_rate\n"
                                      + "\n".join(rows) + "\n")
    bands = []
    fill_between = matplotlib.axes.Axes.fill_between

    def recording_fill_between(ax: matplotlib.axes.Axes, x: object, low: np.ndarray, high: np.ndarray,
                               **kw: object) -> object:
        bands.append((low, high))
        return fill_between(ax, x, low, high, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "fill_between", recording_fill_between)
    plot([tmp_path / "algo"], tmp_path / "curves.png")
    assert len(bands) == 3  # the panels in order: holistic, task_a, success rate
    assert min(float(low.min()) for low, _ in bands[:2]) < -102.0  # return bands are not clipped
    low, high = bands[2]
    assert low.min() == 0.0 and high.max() == 1.0


def test_eval_env_kwargs_drive_the_policy_on_another_world(capsys: pytest.CaptureFixture[str]) -> None:
    """`--env-kwargs '{"drive": "differential"}'` evaluates a holonomic policy on unicycles (other returns)."""
    pick = Path(__file__).resolve().parents[2] / "results" / "paper" / "B" / "madpg_tdec" / "seed_3" / "best.pt"
    returns = {}
    for kwargs in ("", '{"drive": "holonomic"}', '{"drive": "differential"}'):
        assert main(["eval", str(pick), "--episodes", "3", "--env-kwargs", kwargs]) == 0
        returns[kwargs] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["mean_return"]
    assert returns[""] == pytest.approx(returns['{"drive": "holonomic"}'], abs=1e-9)
    assert abs(returns[""] - returns['{"drive": "differential"}']) > 1e-3
    assert main(["eval", str(pick), "--episodes", "1", "--env-kwargs", '{"drive": "mecanum"}']) == 2
    assert "drive must be one of" in _one_line_error(capsys)


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_eval_and_render_of_a_path_that_holds_no_run_exit_2_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", str(tmp_path / "nowhere")]) == 2
    assert "nowhere holds no checkpoint.pt and no seed_*/checkpoint.pt" in _one_line_error(capsys)
    assert main(["render", str(tmp_path), "--out", str(tmp_path / "a.gif")]) == 2
    assert "no checkpoint at" in _one_line_error(capsys)


def test_a_run_whose_environment_module_cannot_be_imported_names_it_and_pythonpath(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "envs"
    folder.mkdir()
    (folder / "tdec_user_env_here.py").write_text("from policy_tiny_env import make  # noqa: F401\n")
    sys.path.insert(0, str(folder))
    try:
        assert main(["train", "--env", "tdec_user_env_here:make", "--algo", "madpg_tdec", "--episodes", "2",
                     "--out", str(tmp_path / "run"), *FAST]) == 0
        capsys.readouterr()
        assert main(["train", "--env", "tdec_user_env_here:no_such_factory", "--out", str(tmp_path / "b"), *FAST]) == 2
        assert "the environment module 'tdec_user_env_here'" in _one_line_error(capsys)
    finally:
        sys.path.remove(str(folder))
        sys.modules.pop("tdec_user_env_here", None)
    assert main(["eval", str(tmp_path / "run"), "--episodes", "1"]) == 2  # the folder is off the path now
    err = _one_line_error(capsys)
    assert "cannot import the environment module 'tdec_user_env_here'" in err and "on PYTHONPATH" in err


def test_a_checkpoint_of_the_wrong_kind_for_the_command_exits_2_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--scenario", "navigation", "--num-agents", "2", "--algo", "madpg_tdec", "--episodes", "4",
                 "--stop-after", "2", "--out", str(tmp_path), "--max-steps", "20", *FAST]) == 0
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "replay.pt"), "--episodes", "1"]) == 2  # an unfinished run keeps its replay
    assert "replay.pt is a replay buffer, not a trained model" in _one_line_error(capsys)
    assert main(["render", str(tmp_path / "replay.pt"), "--out", str(tmp_path / "a.gif")]) == 2
    assert "replay.pt is a replay buffer" in _one_line_error(capsys)


@pytest.mark.parametrize("command", ["train", "eval", "plot", "render", "bench", "graph", "reproduce", "reference"])
def test_every_command_prints_its_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    """`tdec <command> --help` prints the options and exits 0 (a `%` in a field's docstring once broke train's)."""
    with pytest.raises(SystemExit) as ended:
        main([command, "--help"])
    assert ended.value.code == 0
    assert "usage: tdec" in capsys.readouterr().out


def test_mappo_on_a_user_env_with_box_0_1_actions_sends_it_only_actions_inside_the_box_and_keeps_its_task_names(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """mpe2's simple_spread (Box(0, 1)) with tasks named on the env: PPO's Gaussian samples reach the env clipped to
    the Box (PettingZoo warned on each one outside it: 31,191 lines in 1,000 episodes), the learner keeps the
    sample it drew, and the run's sub-tasks carry the env's names, not task1..3."""
    import logging

    sys.path.insert(0, str(Path(__file__).parent))
    try:
        with caplog.at_level(logging.WARNING):
            assert main(["train", "--env", "mpe_spread_tdec:make", "--algo", "mappo_tdec", "--episodes", "8",
                         "--out", str(tmp_path), "--set", "eval_interval=4", "--set", "eval_episodes=1",
                         "--set", "ppo_rollout_steps=50", "--set", "ppo_sort_inputs=false"]) == 0
    finally:
        sys.path.remove(str(Path(__file__).parent))
    outside = [r.getMessage() for r in caplog.records if "outside action space" in r.getMessage()]
    assert outside == [], outside[:3]
    meta = load_checkpoint(tmp_path)["meta"]
    assert meta["task_names"] == ["landmark1", "landmark2", "landmark3"]


def test_the_action_adapter_clips_to_the_box_and_leaves_the_learners_sample_alone() -> None:
    from tdec_policy.core.spec import ActionAdapter, EnvSpec

    spec = EnvSpec(agents=("a", "b"), obs_dim=1, num_tasks=1, task_names=("t",), continuous=True, act_dim=2,
                   num_actions=0, act_low=(0.0, 0.0), act_high=(1.0, 1.0))
    sample = np.array([[2.0, -0.5], [-3.0, 0.25]], np.float32)
    kept = sample.copy()
    sent = ActionAdapter(spec, discrete_learner=False).to_env(sample)
    np.testing.assert_array_equal(sent["a"], [1.0, 0.25])
    np.testing.assert_array_equal(sent["b"], [0.0, 0.625])
    np.testing.assert_array_equal(sample, kept)
