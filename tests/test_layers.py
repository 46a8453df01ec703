"""The layers hold: every ROS-free module imports with rclpy and the ROS messages made unimportable."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
import textwrap

import tdec_policy.core
import tdec_sim.core

# ROS-free: the two `core` subpackages, and the `tdec` command's entry module (it reaches ROS lazily).
CORE_PACKAGES = (tdec_sim.core, tdec_policy.core)


def core_modules() -> list[str]:
    names = ["tdec_policy.cli"]
    for package in CORE_PACKAGES:
        names.append(package.__name__)
        names += [m.name for m in pkgutil.walk_packages(package.__path__, prefix=f"{package.__name__}.")]
    return sorted(names)


def test_every_core_module_imports_without_rclpy_or_ros_messages():
    modules = core_modules()
    assert len(modules) > 20, modules  # the walk found the packages
    script = textwrap.dedent(f"""
        import importlib, sys
        for blocked in ("rclpy", "tdec_msgs", "rosidl_runtime_py", "builtin_interfaces", "std_msgs", "nav_msgs"):
            sys.modules[blocked] = None  # any import of it raises ImportError
        for name in {modules!r}:
            importlib.import_module(name)
        print("imported", len({modules!r}))
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip() == f"imported {len(modules)}"


def test_the_check_would_catch_a_core_module_that_imports_rclpy():
    script = "import sys; sys.modules['rclpy'] = None; import tdec_sim.ros.plumbing"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "import of rclpy halted" in result.stderr
