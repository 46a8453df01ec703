"""The tdec training graph for a full ROS 2 Jazzy install: `ros2 launch tdec_policy graph.launch.py`.

world + N agents + trainer + recorder, the same processes with the same parameters as `tdec graph`
(which is what runs where the `launch` package is not installable), except that no `tdec graph`
monitor follows /world/episode_stats here. Arguments: num_agents (3), episodes (200),
scenario (navigation), algo (madpg_tdec), seed (1), out (runs/launch).
"""

from argparse import Namespace
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tdec_policy.ros.graph_params import graph_parameters


def nodes(context):
    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context)

    n = int(arg("num_agents"))
    args = Namespace(scenario=arg("scenario"), agents=n, episodes=int(arg("episodes")), algo=arg("algo"),
                     seed=int(arg("seed")), out=Path(arg("out")), episode_length=0, no_record=False, set=[],
                     resume=False)
    params = {name: p["ros__parameters"] for name, p in graph_parameters(args).items()}
    params["world"]["min_stats_subscribers"] = 1  # the recorder; `tdec graph` also counts its monitor
    return [
        Node(package="tdec_policy", executable="record", name="recorder", parameters=[params["recorder"]]),
        Node(package="tdec_policy", executable="trainer", name="trainer", parameters=[params["trainer"]]),
        *(Node(package="tdec_policy", executable="agent", arguments=["--id", str(i)], namespace=f"robot{i}",
               parameters=[params[f"/robot{i}/agent"]]) for i in range(1, n + 1)),
        Node(package="tdec_sim", executable="world", name="world", parameters=[params["world"]]),
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("num_agents", default_value="3"),
        DeclareLaunchArgument("episodes", default_value="200"),
        DeclareLaunchArgument("scenario", default_value="navigation"),
        DeclareLaunchArgument("algo", default_value="madpg_tdec"),
        DeclareLaunchArgument("seed", default_value="1"),
        DeclareLaunchArgument("out", default_value="runs/launch"),
        OpaqueFunction(function=nodes),
    ])
