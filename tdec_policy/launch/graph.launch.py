"""The tdec training graph for a full ROS 2 Jazzy install: `ros2 launch tdec_policy graph.launch.py`.

world + N agents + trainer + recorder, the same processes with the same parameters as `tdec graph`
(which is what runs where the `launch` package is not installable), except that no `tdec graph`
monitor follows /world/episode_stats here. Arguments: num_agents (3), episodes (200),
scenario (navigation), algo (madpg_tdec), seed (1), out (runs/launch), namespace ("": the fleet's
namespace; /clock, /tf and /tf_static are then remapped into it, as `tdec graph --namespace` does).
"""

from argparse import Namespace
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tdec_policy.ros.graph_params import graph_parameters, node_key
from tdec_sim.ros.plumbing import CLOCK, TF, TF_STATIC


def nodes(context):
    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context)

    n = int(arg("num_agents"))
    ns = arg("namespace").strip("/")
    args = Namespace(scenario=arg("scenario"), agents=n, episodes=int(arg("episodes")), algo=arg("algo"),
                     seed=int(arg("seed")), out=Path(arg("out")), episode_length=0, no_record=False, set=[],
                     resume=False, namespace=ns)
    params = {name: p["ros__parameters"] for name, p in graph_parameters(args).items()}
    params[node_key(ns, "world")]["min_stats_subscribers"] = 1  # the recorder; `tdec graph` also counts its monitor
    fleet = f"/{ns}" if ns else None
    remaps = [(name, f"/{ns}{name}") for name in (CLOCK, TF, TF_STATIC)] if ns else []

    def node(package: str, executable: str, key: str, **kwargs):
        return Node(package=package, executable=executable, parameters=[params[node_key(ns, key)]],
                    remappings=remaps, **kwargs)

    return [
        node("tdec_policy", "record", "recorder", name="recorder", namespace=fleet),
        node("tdec_policy", "trainer", "trainer", name="trainer", namespace=fleet),
        *(node("tdec_policy", "agent", f"robot{i}/agent", arguments=["--id", str(i)],
               namespace=f"{fleet or ''}/robot{i}".lstrip("/")) for i in range(1, n + 1)),
        node("tdec_sim", "world", "world", name="world", namespace=fleet),
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("num_agents", default_value="3"),
        DeclareLaunchArgument("episodes", default_value="200"),
        DeclareLaunchArgument("scenario", default_value="navigation"),
        DeclareLaunchArgument("algo", default_value="madpg_tdec"),
        DeclareLaunchArgument("seed", default_value="1"),
        DeclareLaunchArgument("out", default_value="runs/launch"),
        DeclareLaunchArgument("namespace", default_value=""),
        OpaqueFunction(function=nodes),
    ])
