"""`tdec graph` end to end: the whole graph as processes, its run directory, and a clean Ctrl-C."""

from __future__ import annotations

import csv
import json
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Reader

from tdec_policy.ros.launching import executable_path

ROOT = Path(__file__).resolve().parent.parent


def tdec_graph(out: Path, episodes: int, *extra: str) -> list[str]:
    return [str(executable_path("tdec_policy", "tdec")), "graph", "--scenario", "navigation", "--agents", "2",
            "--episodes", str(episodes), "--episode-length", "20", "--out", str(out),
            "--set", "learning_starts=64", "--set", "batch_size=32", *extra]


def survivors(out: Path) -> list[str]:
    """Processes still running with this run's parameters file on their command line."""
    found = subprocess.run(["pgrep", "-af", str(out / "params.yaml")], capture_output=True, text=True).stdout
    return [line for line in found.splitlines() if "pgrep" not in line]


def test_graph_runs_world_agents_trainer_and_recorder_and_leaves_a_complete_run_directory(tmp_path: Path):
    out = tmp_path / "run"
    result = subprocess.run(tdec_graph(out, 6), capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "0 missing, 0 misaligned" in result.stdout
    assert "final policy without exploration (tdec eval, 20 episodes): return" in result.stdout
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in rows] == list(range(6))
    assert {"target1", "target2", "holistic_return"} <= set(rows[0])
    assert (out / "learning_curve.png").stat().st_size > 10_000
    assert (out / "checkpoints" / "checkpoint.pt").is_file()
    params = yaml.safe_load((out / "params.yaml").read_text())
    assert {"world", "trainer", "recorder", "/robot1/agent", "/robot2/agent"} <= set(params)
    for name in ("world", "trainer", "recorder", "agent1", "agent2"):
        assert (out / "logs" / f"{name}.log").is_file()
    with Reader(out / "bag") as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/robot1/reward"] == counts["/robot2/action"] == 6 * 20
    assert survivors(out) == []
    evaluation = subprocess.run([str(executable_path("tdec_policy", "tdec")), "eval", str(out / "checkpoints"),
                                 "--episodes", "3"], capture_output=True, text=True, timeout=120)
    assert evaluation.returncode == 0, evaluation.stderr
    summary = json.loads(evaluation.stdout.strip().splitlines()[-1])
    assert (summary["scenario"], summary["algo"], summary["episodes"]) == ("navigation", "madpg_tdec", 3)
    assert len(summary["task_returns"]) == 2

    again = subprocess.run(tdec_graph(out, 2), capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "trainer: 0 updates on 40 transitions" in again.stdout, "without --resume a second run starts afresh"
    assert len(list(out.glob("checkpoints_*"))) == len(list(out.glob("bag_*"))) == 1, "the first run's data is kept"


def test_ctrl_c_stops_every_process_of_the_graph(tmp_path: Path):
    out = tmp_path / "run"
    graph = subprocess.Popen(tdec_graph(out, 10_000), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while not (out / "episodes.csv").exists() or len((out / "episodes.csv").read_text().splitlines()) < 3:
        assert graph.poll() is None, graph.stdout.read()
        assert time.monotonic() < deadline, "no episode finished within 120 s"
        time.sleep(0.2)
    assert len(survivors(out)) == 5, "world, two agents, trainer and recorder should be running"
    graph.send_signal(signal.SIGINT)
    output, _ = graph.communicate(timeout=60)
    assert graph.returncode == 0, output[-3000:]
    assert survivors(out) == [], "Ctrl-C must leave no process of the graph behind"
    assert (out / "checkpoints" / "checkpoint.pt").is_file(), "the trainer checkpoints when stopped"
    assert "learning curve:" in output


def test_the_published_pick_drives_its_own_fleet_and_the_run_ends_beside_its_yardsticks(tmp_path: Path):
    """`--pick-episodes`: the world's published pick drives three robots through the stock agents on tdec eval's
    test seeds, beside the training fleet, scoring what its published test recorded; the closing table puts the
    trained team beside it, the controller, random actions and standing still on the same seeds; `--view` serves
    the graph to Foxglove."""
    from tdec_policy.core.published import published_models
    from tdec_policy.core.reproduce import read_trials

    out = tmp_path / "run"
    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    command = [*tdec_graph(out, 2, "--pick-episodes", "2", "--test-episodes", "3", "--view", "--view-port",
                           str(port))]
    command[command.index("--agents") + 1] = "3"
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    pick = next(m for m in published_models(ROOT) if m.name == "B_navigation")
    with open(out / "pick" / "episodes.csv") as f:
        episodes = list(csv.DictReader(f))
    trials = read_trials(pick.record_path)[:2]
    assert [int(e["steps"]) for e in episodes] == [50, 50], "the pick runs its world's own episodes"
    for episode, trial in zip(episodes, trials, strict=True):
        assert float(episode["holistic_return"]) == pytest.approx(trial["return"], abs=1e-9)
        assert bool(int(episode["success"])) == trial["success"]
    params = yaml.safe_load((out / "params.yaml").read_text())
    assert params["/pick/world"]["ros__parameters"]["seed_each_episode"] is True
    assert params["/pick/robot1/agent"]["ros__parameters"]["checkpoint"] == str(pick.folder.resolve())
    assert "published pick B_navigation on the graph (the stock agents loading it), 2 test episodes" in result.stdout
    table = result.stdout[result.stdout.index("on the same 3 test episodes"):].splitlines()[2:7]
    assert [row.split("  ")[1].strip() for row in table] == [
        "trained here (madpg_tdec, 2 episodes)", "published pick (B_navigation, mappo_tdec)", "controller",
        "random actions", "standing still"]
    assert "% of the way from random actions to the controller" in result.stdout
    assert f"live view: ws://localhost:{port}" in result.stdout
    assert f"serving the graph to Foxglove on ws://127.0.0.1:{port}" in (out / "logs" / "view.log").read_text()
    assert (out / "learning_curve.png").stat().st_size > 10_000
    assert survivors(out) == []
