"""The planner baseline on the world with walls: its paths keep off walls, it beats the wall-blind controller,
and `tdec reference` / `tdec train` take obstacles' settings and refuse bad ones in one line (exit 2)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tdec_policy.cli import main
from tdec_policy.core.planner import Planner
from tdec_policy.core.reference import evaluate_reference
from tdec_sim.core.scenarios import make_env
from tdec_sim.core.scenarios.obstacles import shipped_map

ROOMS = str(shipped_map("rooms"))


def test_planned_paths_run_through_free_space_to_each_assigned_target() -> None:
    env = make_env("obstacles", num_agents=4, map=str(shipped_map("warehouse")))
    env.reset(seed=11)
    planner = Planner(env)
    planner.reset()
    planner.actions()
    assert sorted(planner.target.tolist()) == [0, 1, 2, 3]  # one robot per target
    free_space = env.world.free_space
    for i, line in enumerate(planner.paths()):
        assert np.allclose(line[0], env.snapshot().robot_positions[i])
        assert np.allclose(line[-1], env.snapshot().target_positions[planner.target[i]])
        rows, cols, inside = free_space.cell_of(line)
        assert inside.all()
        assert free_space.clearance[rows, cols].min() > 0.1  # the robot's body (0.15 m) never reaches into a wall


def test_plan_beats_the_wall_blind_controller_on_a_shipped_map() -> None:
    plan = evaluate_reference("obstacles", "plan", 4, map=ROOMS, num_agents=2)
    steer = evaluate_reference("obstacles", "steer", 4, map=ROOMS, num_agents=2)
    assert plan["success_rate"] >= 0.75 > steer["success_rate"]
    assert plan["mean_return"] > steer["mean_return"] + 100.0
    assert plan["contacts_per_episode"] < steer["contacts_per_episode"]


def test_reference_writes_its_result_with_the_command_that_reproduces_it(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plan.json"
    kwargs = {"map": ROOMS, "max_steps": 20}
    args = ["reference", "--scenario", "obstacles", "--policy", "plan", "--episodes", "2", "--num-agents", "2",
            "--env-kwargs", json.dumps(kwargs), "--out", str(out)]
    assert main(args) == 0
    record = json.loads(out.read_text())
    assert record["episodes"] == 2 and record["env_kwargs"] == {**kwargs, "num_agents": 2}
    assert shlex.split(record["command"]) == ["tdec", *args]
    assert "plan on obstacles, 2 episodes" in capsys.readouterr().out
    again = evaluate_reference("obstacles", "plan", 2, **record["env_kwargs"])
    assert again["mean_return"] == record["mean_return"]


def test_reference_renders_the_planner_with_walls_beams_and_paths(tmp_path: Path) -> None:
    gif = tmp_path / "plan.gif"
    assert main(["reference", "--scenario", "obstacles", "--policy", "plan", "--num-agents", "2",
                 "--env-kwargs", json.dumps({"map": ROOMS, "max_steps": 3}), "--render", str(gif), "--seed", "3"]) == 0
    assert Image.open(gif).n_frames == 4  # the start and one frame per step


@pytest.mark.parametrize(("args", "message"), [
    (["--scenario", "navigation", "--policy", "plan"], "needs walls"),
    (["--scenario", "obstacles", "--env-kwargs", '{"map": "missing.yaml"}'], "missing.yaml does not exist"),
    (["--scenario", "obstacles", "--episodes", "0"], "--episodes must be positive"),
    (["--scenario", "obstacles", "--env-kwargs", "[1, 2]"], "must be a JSON object"),
    (["--scenario", "obstacles", "--num-agents", "-3"], "--num-agents must be positive"),
    (["--scenario", "obstacles", "--env-kwargs", '{"num_beams": 0}'], "num_beams"),
])
def test_reference_refuses_bad_settings_in_one_line(args: list[str], message: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reference", "--episodes", "1", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_train_on_a_missing_map_says_so_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--scenario", "obstacles", "--env-kwargs", '{"map": "missing.yaml"}', "--episodes", "1",
                 "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tdec train: map file missing.yaml does not exist") and err.count("\n") == 1
