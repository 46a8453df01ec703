"""The workspace as users meet it: interfaces importable, the `ros2 run` layout, delivery across processes."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory

from harness import Probe
from tdec_msgs.msg import ActorWeights, RewardVector
from tdec_policy.ros.launching import executable_path
from tdec_sim.ros.plumbing import TRAINING_QOS, WEIGHTS_QOS

ROOT = Path(__file__).resolve().parents[1]
PYTHON_PACKAGES = {"tdec_sim": "tdec-sim", "tdec_policy": "tdec-policy"}


def interface_names() -> list[str]:
    share = Path(get_package_share_directory("tdec_msgs"))
    return sorted(f"{kind}/{p.stem}" for kind in ("msg", "srv") for p in (share / kind).glob(f"*.{kind}"))


def test_every_interface_type_imports_in_a_fresh_shell_after_sourcing_env_sh() -> None:
    names = interface_names()
    assert {"msg/RewardVector", "msg/ActorWeights", "srv/StepSimulation", "srv/ResetSimulation"} <= set(names)
    code = "; ".join(["import rclpy, importlib"] + [
        f"getattr(importlib.import_module('tdec_msgs.{kind}'), '{name}')()" for kind, name in
        (n.split("/") for n in names) if kind == "msg"] + [
        f"getattr(importlib.import_module('tdec_msgs.srv'), '{n.split('/')[1]}').Request()"
        for n in names if n.startswith("srv/")] + ["print('imported', len(" + repr(names) + "))"])
    clean_env = {k: v for k, v in os.environ.items()
                 if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH", "VIRTUAL_ENV", "COLCON_PREFIX_PATH")}
    clean_env["PATH"] = "/usr/local/bin:/usr/bin:/bin"
    result = subprocess.run(["bash", "-c", f"source {ROOT}/env.sh && python -c \"{code}\" && command -v tdec world"],
                            capture_output=True, text=True, env=clean_env, timeout=60)
    assert result.returncode == 0, result.stderr
    assert f"imported {len(names)}" in result.stdout
    assert result.stdout.count("/lib/") == 2, "tdec and world must be on PATH after sourcing env.sh"


@pytest.mark.parametrize("package", sorted(PYTHON_PACKAGES))
def test_every_executable_is_where_ros2_run_looks_and_the_package_is_indexed(package: str) -> None:
    scripts = [ep.name for ep in distribution(PYTHON_PACKAGES[package]).entry_points if ep.group == "console_scripts"]
    assert scripts, f"{package} declares no executables"
    prefix = Path(get_package_prefix(package))
    assert prefix == ROOT / "ros_ws" / "install" / package
    for script in scripts:
        path = executable_path(package, script)
        assert path == prefix / "lib" / package / script and os.access(path, os.X_OK)
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file()
    assert (prefix / "share" / package / "package.xml").is_file()


def test_interface_package_is_indexed_with_its_type_support() -> None:
    prefix = Path(get_package_prefix("tdec_msgs"))
    index = prefix / "share" / "ament_index" / "resource_index"
    assert (index / "packages" / "tdec_msgs").is_file()
    registered = (index / "rosidl_interfaces" / "tdec_msgs").read_text().split()
    assert "msg/RewardVector.msg" in registered or "msg/RewardVector.idl" in registered


def test_packages_declare_standard_format_3_manifests() -> None:
    for package in ("tdec_msgs", "tdec_sim", "tdec_policy"):
        manifest = (ROOT / package / "package.xml").read_text()
        assert re.search(r'<package format="3">', manifest), package
        assert f"<name>{package}</name>" in manifest


# Third-party Python imports -> rosdep keys (rosdistro's rosdep/python.yaml); None: no key exists (pip).
PYTHON_DEPENDENCIES = {
    "tdec_sim": {"numpy": "python3-numpy", "yaml": "python3-yaml", "gymnasium": "python3-gymnasium-pip",
                 "pymunk": None, "pettingzoo": None},
    "tdec_policy": {"numpy": "python3-numpy", "yaml": "python3-yaml", "torch": "python3-torch",
                    "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "gymnasium": "python3-gymnasium-pip",
                    "tensorboard": "python3-tensorboard-pip", "mcap": "mcap-ros2-support"},
}


def test_manifests_declare_the_python_dependencies_that_have_rosdep_keys() -> None:
    for package, deps in PYTHON_DEPENDENCIES.items():
        manifest = (ROOT / package / "package.xml").read_text()
        for module, key in deps.items():
            if key is None:
                assert module in manifest, f"{package}: say that {module} has no rosdep key"
            else:
                assert f"<exec_depend>{key}</exec_depend>" in manifest, f"{package}: {module} needs {key}"


def run_publisher(processes, kind: str, count: int, floats: int = 0):
    return processes.start([sys.executable, str(ROOT / "tests" / "cross_process_publisher.py"), kind, str(count),
                            str(floats)], name=f"publisher-{kind}")


def test_reward_vectors_published_in_another_process_all_arrive_intact(processes) -> None:
    probe = Probe()
    try:
        got = probe.collect(RewardVector, "/robot2/reward", TRAINING_QOS)
        count = 500
        publisher = run_publisher(processes, "reward", count)
        probe.spin_until(lambda: len(got) == count, 60, f"{count} reward vectors")
        assert publisher.wait(30) == 0, processes.log_of(publisher)
    finally:
        probe.close()
    assert [(m.episode, m.step) for m in got] == [(i // 50, i % 50) for i in range(count)]
    last = got[-1]
    assert list(last.rewards) == [-0.5 * (count - 1), 0.25, -1.0]
    assert list(last.task_names) == ["target1", "target2", "target3"]
    assert last.total == pytest.approx(sum(last.rewards)) and last.done


@pytest.mark.parametrize("floats", [4_096, 65_536])
def test_actor_weights_of_realistic_size_cross_processes_and_latch_for_late_subscribers(processes, floats) -> None:
    publisher = run_publisher(processes, "weights", 3, floats)
    probe = Probe()
    try:
        got = probe.collect(ActorWeights, "/robot1/actor_weights", WEIGHTS_QOS)
        probe.spin_until(lambda: bool(got) and got[-1].version == 3, 60, "the newest weights")
        assert publisher.wait(30) == 0, processes.log_of(publisher)
    finally:
        probe.close()
    newest = got[-1]
    assert [t.shape[0] for t in newest.tensors] == [floats] * 3
    assert newest.tensors[2].data[0] == pytest.approx(2.0 + 2) and len(newest.tensors[0].data) == floats
