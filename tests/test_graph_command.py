"""`tdec graph` end to end: the whole graph as processes, its run directory, and a clean Ctrl-C."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import time
from pathlib import Path

import yaml
from rosbags.rosbag2 import Reader

from tdec_policy.ros.launching import executable_path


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
