"""The layers hold: every ROS-free module imports with rclpy and the ROS messages made unimportable, and
no core module names a ``ros`` module in any import (top level, inside a function, or an importlib string).
"""

from __future__ import annotations

import ast
import importlib.util
import pkgutil
import subprocess
import sys
import textwrap
from pathlib import Path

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


_IMPORT_CALLS = {"import_module", "__import__", "find_spec"}  # importlib.import_module("x"), __import__("x"), ...


def imported_names(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source``: statements anywhere, relative ones resolved,
    and the constant first argument of ``import_module`` / ``__import__`` / ``find_spec`` calls."""
    package = module if is_package else module.rpartition(".")[0]
    names = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = importlib.util.resolve_name("." * node.level + (node.module or ""), package) if node.level \
                else node.module or ""
            names.append((node.lineno, base))
            names += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]  # from pkg import ros
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if called in _IMPORT_CALLS:
                names.append((node.lineno, node.args[0].value))
    return names


def ros_imports(source: str, module: str, is_package: bool = False) -> list[str]:
    return [f"{module}:{line} imports {name}" for line, name in imported_names(source, module, is_package)
            if "ros" in name.split(".")]


def test_no_core_module_names_a_ros_module_in_any_import():
    checked, offences = 0, []
    for package in CORE_PACKAGES:
        spec = importlib.util.find_spec(package.__name__)
        offences += ros_imports(Path(spec.origin).read_text(), package.__name__, is_package=True)
        for info in pkgutil.walk_packages(package.__path__, prefix=f"{package.__name__}."):
            spec = importlib.util.find_spec(info.name)
            offences += ros_imports(Path(spec.origin).read_text(), info.name, info.ispkg)
            checked += 1
    assert checked > 20
    assert offences == []


def test_the_import_check_sees_lazy_relative_and_importlib_imports_of_ros():
    source = textwrap.dedent("""
        import numpy
        from tdec_policy.core import nets
        def later():
            from tdec_policy.ros.bench import soak
        def relative():
            from ..ros import graph
        def by_name():
            import importlib
            return importlib.import_module("tdec_sim.ros.plumbing")
        def from_package():
            from tdec_policy import ros
    """)
    found = ros_imports(source, "tdec_policy.core.example")
    assert sorted(found) == sorted(f"tdec_policy.core.example:{line} imports {name}" for line, name in [
        (5, "tdec_policy.ros.bench"), (5, "tdec_policy.ros.bench.soak"), (7, "tdec_policy.ros"),
        (7, "tdec_policy.ros.graph"), (10, "tdec_sim.ros.plumbing"), (12, "tdec_policy.ros")])


def import_graph(modules: dict[str, tuple[str, bool]]) -> dict[str, set[str]]:
    """Module -> the core modules it imports anywhere (top level or lazily), from ``{name: (source, is_package)}``.

    ``from pkg import name`` counts as an import of ``pkg.name`` when that is a module, else of ``pkg``.
    """
    graph: dict[str, set[str]] = {}
    for name, (source, is_package) in modules.items():
        edges = set()
        for _, imported in imported_names(source, name, is_package):
            while imported and imported not in modules:
                imported = imported.rpartition(".")[0]
            if imported and imported != name:
                edges.add(imported)
        graph[name] = edges
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected group of more than one module (each one holds at least one cycle), sorted."""
    import networkx as nx

    return sorted(sorted(group) for group in nx.strongly_connected_components(nx.DiGraph(
        [(a, b) for a, targets in graph.items() for b in targets])) if len(group) > 1)


def _core_sources() -> dict[str, tuple[str, bool]]:
    sources = {}
    for package in CORE_PACKAGES:
        spec = importlib.util.find_spec(package.__name__)
        sources[package.__name__] = (Path(spec.origin).read_text(), True)
        for info in pkgutil.walk_packages(package.__path__, prefix=f"{package.__name__}."):
            sources[info.name] = (Path(importlib.util.find_spec(info.name).origin).read_text(), info.ispkg)
    return sources


def test_no_import_cycle_among_core_modules():
    sources = _core_sources()
    assert len(sources) > 20
    assert import_cycles(import_graph(sources)) == []


def test_the_cycle_check_sees_a_cycle_through_a_lazy_import_and_a_package():
    modules = {
        "pkg": ("", True),
        "pkg.algos": ("from pkg.algos import ppo", True),
        "pkg.algos.ppo": ("from pkg.reference import GAIN", False),
        "pkg.reference": ("def f():\n    from pkg.evaluate import SEEDS", False),
        "pkg.evaluate": ("from pkg import train", False),
        "pkg.train": ("import pkg.algos", False),
        "pkg.leaf": ("import numpy", False),
    }
    assert import_cycles(import_graph(modules)) == [
        ["pkg.algos", "pkg.algos.ppo", "pkg.evaluate", "pkg.reference", "pkg.train"]]
