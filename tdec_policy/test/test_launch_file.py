"""graph.launch.py starts what `tdec graph` starts, with its parameters (launch itself is not installable here).

The ROS 2 `launch` and `launch_ros` packages are replaced by stand-ins that record what the file
asks for, so the file's own logic runs unchanged.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from argparse import Namespace
from pathlib import Path

import pytest

from tdec_policy.ros.graph_params import graph_parameters

LAUNCH_FILE = Path(__file__).resolve().parents[1] / "launch" / "graph.launch.py"


class _Recorded:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name: str) -> None:
        self.name = name

    def perform(self, context: dict[str, str]) -> str:
        return context[self.name]


@pytest.fixture
def launch_file(monkeypatch: pytest.MonkeyPatch) -> types.ModuleType:
    stand_ins = {
        "launch": {"LaunchDescription": _Recorded},
        "launch.actions": {"DeclareLaunchArgument": _Recorded, "OpaqueFunction": _Recorded},
        "launch.substitutions": {"LaunchConfiguration": _LaunchConfiguration},
        "launch_ros": {},
        "launch_ros.actions": {"Node": _Recorded},
    }
    for name, attrs in stand_ins.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("graph_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_launch_file_starts_the_graph_of_tdec_graph_with_its_parameters(launch_file, tmp_path: Path):
    declared = {a.args[0]: a.kwargs["default_value"] for a in launch_file.generate_launch_description().args[0]
                if isinstance(a, _Recorded) and "default_value" in a.kwargs}
    context = {**declared, "num_agents": "2", "out": str(tmp_path)}
    nodes = launch_file.nodes(context)
    started = [(n.kwargs["package"], n.kwargs["executable"], n.kwargs.get("namespace")) for n in nodes]
    assert started == [("tdec_policy", "record", None), ("tdec_policy", "trainer", None),
                       ("tdec_policy", "agent", "robot1"), ("tdec_policy", "agent", "robot2"),
                       ("tdec_sim", "world", None)]
    expected = graph_parameters(Namespace(scenario="navigation", agents=2, episodes=200, algo="madpg_tdec", seed=1,
                                          out=tmp_path, episode_length=0, no_record=False, set=[], resume=False))
    given = {n.kwargs.get("name") or f"/robot{n.kwargs['arguments'][1]}/agent": n.kwargs["parameters"][0]
             for n in nodes}
    for name, params in expected.items():
        want = dict(params["ros__parameters"])
        if name == "world":
            assert given[name].pop("min_stats_subscribers") == 1, "only the recorder follows episode stats here"
            want.pop("min_stats_subscribers")
        assert given[name] == want, name


def test_the_launch_file_puts_the_fleet_in_a_namespace_with_its_clock_and_tf(launch_file, tmp_path: Path):
    declared = {a.args[0]: a.kwargs["default_value"] for a in launch_file.generate_launch_description().args[0]
                if isinstance(a, _Recorded) and "default_value" in a.kwargs}
    assert declared["namespace"] == ""
    nodes = launch_file.nodes({**declared, "num_agents": "2", "out": str(tmp_path), "namespace": "fleet1"})
    assert [n.kwargs.get("namespace") for n in nodes] == ["/fleet1", "/fleet1", "fleet1/robot1", "fleet1/robot2",
                                                          "/fleet1"]
    for n in nodes:
        assert n.kwargs["remappings"] == [("/clock", "/fleet1/clock"), ("/tf", "/fleet1/tf"),
                                          ("/tf_static", "/fleet1/tf_static")]
    expected = graph_parameters(Namespace(scenario="navigation", agents=2, episodes=200, algo="madpg_tdec", seed=1,
                                          out=tmp_path, episode_length=0, no_record=False, set=[], resume=False,
                                          namespace="fleet1"))
    assert set(expected) == {"/fleet1/world", "/fleet1/trainer", "/fleet1/recorder", "/fleet1/robot1/agent",
                             "/fleet1/robot2/agent"}, "params-file keys must name the namespaced nodes"
    assert nodes[2].kwargs["parameters"][0] == expected["/fleet1/robot1/agent"]["ros__parameters"]


def test_the_launch_file_starts_several_fleets_and_one_trainer_as_tdec_graph_fleets_does(launch_file, tmp_path: Path):
    declared = {a.args[0]: a.kwargs["default_value"] for a in launch_file.generate_launch_description().args[0]
                if isinstance(a, _Recorded) and "default_value" in a.kwargs}
    assert declared["fleets"] == "1"
    nodes = launch_file.nodes({**declared, "num_agents": "2", "out": str(tmp_path), "fleets": "2"})
    assert [(n.kwargs["executable"], n.kwargs.get("namespace")) for n in nodes] == [
        ("record", None), ("trainer", None), ("agent", "fleet1/robot1"), ("agent", "fleet1/robot2"),
        ("world", "/fleet1"), ("agent", "fleet2/robot1"), ("agent", "fleet2/robot2"), ("world", "/fleet2")]
    assert nodes[1].kwargs["parameters"][0]["fleets"] == ["fleet1", "fleet2"]
    assert nodes[1].kwargs["remappings"] == []
    assert nodes[7].kwargs["remappings"][0] == ("/clock", "/fleet2/clock")
    assert [nodes[i].kwargs["parameters"][0]["seed"] for i in (4, 7)] == [1, 2], "each fleet its own seed"
