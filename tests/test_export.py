"""`tdec export`: every published actor as ONNX, held to the numpy forward; the deploy node on onnxruntime.

The ONNX graph repeats the numpy forward (its fixed-order sums, its tanh, the input order, the hold), so
onnxruntime's actions are expected to be the numpy forward's to the bit; the tests allow 1e-5, and
show that the comparison tells a graph without its hold term apart.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from rclpy.qos import QoSProfile
from test_deploy import RobotStack
from test_published_models import PUBLISHED

from harness import Probe
from tdec_policy.core.algos import algo_info
from tdec_policy.core.export import (
    TOLERANCE,
    build_mlp_actor,
    check_onnx,
    checkpoint_actors,
    export_onnx,
    exporter_for,
    record_observations,
    scenario_env,
    sidecar_path,
)
from tdec_policy.core.nets import actor_from_state_dict
from tdec_policy.ros.launching import executable_path
from tdec_sim.core.scenarios.navigation import navigation_observations

ROOT = Path(__file__).resolve().parent.parent
B_PICK = ROOT / "results" / "published" / "B_navigation"
OBSERVATIONS = 1000


def tdec(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(executable_path("tdec_policy", "tdec")), *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


def one_line_refusals(cases: list[tuple[list[str], str]]) -> None:
    """Each command (started at once: each only imports and refuses) exits 2 with one line naming ``expected``."""
    started = [(subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT), argv,
                expected) for argv, expected in cases]
    for proc, argv, expected in started:
        out, err = proc.communicate(timeout=300)
        lines = [line for line in (out + err).splitlines() if line.strip() and "RTPS_TRANSPORT_SHM" not in line]
        assert proc.returncode == 2 and len(lines) == 1 and expected in lines[0], (argv[1:], proc.returncode, lines)


# The published actors (results/published: the models a user loads), one per kind that exports: every other pick's
# actor is one of these kinds (mlp with or without the input order and the hold term), its export the same code.
PUBLISHED_ACTORS = [m for m in PUBLISHED if algo_info(m.learner).exports_actors]


@pytest.mark.parametrize("published", PUBLISHED_ACTORS, ids=[m.name for m in PUBLISHED_ACTORS])
def test_the_onnx_actor_acts_as_the_numpy_forward_on_recorded_observations(published, tmp_path: Path) -> None:
    checkpoint = ROOT / published.file
    onnx_file = tmp_path / "policy.onnx"
    export_onnx(checkpoint, onnx_file, check=0)
    meta, states = checkpoint_actors(checkpoint)
    actors = [actor_from_state_dict(state) for state in states]
    observations, robot_ids = record_observations(meta, actors, OBSERVATIONS)
    assert len(observations) == OBSERVATIONS and set(robot_ids) == set(range(1, len(actors) + 1))
    error = check_onnx(onnx_file, actors, observations, robot_ids)
    print(f"{published.name}: max |onnx - numpy| over {OBSERVATIONS} observations = {error:.3g}")
    assert error <= TOLERANCE


def test_the_comparison_tells_the_residual_pick_from_its_graph_without_the_hold(tmp_path: Path) -> None:
    """The B pick acts mostly through its hold (the controller's PD law): a graph that left it out is far off."""
    import onnx

    meta, states = checkpoint_actors(B_PICK)
    actors = [actor_from_state_dict(state) for state in states]
    graph, folded = build_mlp_actor([{k: v for k, v in state.items() if k != "hold_term"} for state in states])
    assert folded["hold_term"] is None and exporter_for(states).name == "mlp"
    onnx.save(onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)]), tmp_path / "x.onnx")
    observations, robot_ids = record_observations(meta, actors, 200)
    assert check_onnx(tmp_path / "x.onnx", actors, observations, robot_ids) > 0.1


def test_tdec_export_writes_the_model_and_a_sidecar_a_stack_can_build_its_observation_from(tmp_path: Path) -> None:
    onnx_file = tmp_path / "policy.onnx"
    result = tdec("export", str(B_PICK.relative_to(ROOT)), "--onnx", str(onnx_file))
    assert result.returncode == 0, result.stderr
    assert str(onnx_file) in result.stdout and str(sidecar_path(onnx_file)) in result.stdout
    assert "backend:=onnxruntime" in result.stdout, "it says what to run next"
    info = json.loads(sidecar_path(onnx_file).read_text())
    meta, _ = checkpoint_actors(B_PICK)
    env = scenario_env(meta)
    assert [(b["name"], b["size"]) for b in info["observation_layout"]] == env.observation_layout()
    assert info["inputs"]["observation"]["shape"] == ["batch", 14] and info["robots"] == 3
    assert (info["outputs"]["action"]["low"], info["outputs"]["action"]["high"]) == ([-1.0, -1.0], [1.0, 1.0])
    assert info["scenario_settings"]["train_env_kwargs"] == '{"collision_penalty": -0.25}'
    assert info["folded_in"]["hold_term"] and info["folded_in"]["input_order"]
    assert info["folded_in"]["observation_normaliser"] == "folded into the first layer"
    assert info["dynamics"]["velocity_gain"] == pytest.approx(env.dynamics.gain)
    assert info["check"]["observations"] == 1000 and info["check"]["max_abs_error"] <= TOLERANCE


def test_tdec_export_refuses_bad_input_in_one_line(tmp_path: Path) -> None:
    tdec_export = [str(executable_path("tdec_policy", "tdec")), "export"]
    onnx_file = ["--onnx", str(tmp_path / "policy.onnx")]
    one_line_refusals([
        ([*tdec_export, "results/published/no_such_model", *onnx_file], "no checkpoint at"),
        ([*tdec_export, "results/published/A_treasure_hunt", *onnx_file], "which has no actor networks to export"),
        ([*tdec_export, "results/published/B_navigation", "--check", "-1", *onnx_file],
         "argument --check: -1 is below 0"),
    ])
    assert not (tmp_path / "policy.onnx").exists()


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    onnx_file = tmp_path_factory.mktemp("export") / "policy.onnx"
    export_onnx(B_PICK, onnx_file, check=0)
    return onnx_file


def test_deploy_on_onnxruntime_commands_what_the_numpy_forward_commands(processes, ros_domain, exported: Path):
    meta, states = checkpoint_actors(B_PICK)
    actor, dynamics = actor_from_state_dict(states[0]), scenario_env(meta).dynamics
    probe = Probe()
    try:
        stack = RobotStack(probe)
        twists = probe.collect(Twist, "/robot1/cmd_vel", QoSProfile(depth=10))
        deploy = processes.ros2_run("tdec_policy", "deploy", "--id", "1", "--ros-args", "-p",
                                    f"checkpoint:={exported}", "-p", "backend:=onnxruntime")
        ids = sorted(stack.positions)
        positions = np.array([stack.positions[j] for j in ids])
        obs = navigation_observations(positions, np.zeros((3, 2)), np.array(stack.targets))[0]
        expected = dynamics.velocity_after(np.zeros(2), actor.act(obs))
        assert np.abs(expected).max() > 0.05, "the numpy forward moves robot 1 here"
        probe.spin_until(lambda: bool(twists) and np.allclose([twists[-1].linear.x, twists[-1].linear.y], expected,
                                                              rtol=0, atol=1e-6), 60, "robot 1's onnxruntime command")
        assert "(onnxruntime)" in processes.log_of(deploy)
    finally:
        probe.close()


def test_deploy_refuses_a_backend_it_does_not_have_or_a_file_of_the_other_backend(ros_domain, exported: Path):
    deploy = [str(executable_path("tdec_policy", "deploy")), "--id", "1", "--ros-args", "-p"]
    one_line_refusals([
        ([*deploy, f"checkpoint:={exported}", "-p", "backend:=tensorrt"],
         "parameter backend:='tensorrt' is not allowed (allowed: one of numpy, onnxruntime)"),
        ([*deploy, f"checkpoint:={exported}"], "an ONNX export runs with -p backend:=onnxruntime"),
        ([*deploy, f"checkpoint:={B_PICK}", "-p", "backend:=onnxruntime"], "is not an ONNX export: write one with"),
    ])
