"""The tdec training graph for a full ROS 2 Jazzy install: `ros2 launch tdec_policy graph.launch.py`.

world + N agents + trainer + recorder, the same processes with the same parameters as `tdec graph`
(which is what runs where the `launch` package is not installable), except that no `tdec graph`
monitor follows /world/episode_stats here. Arguments: num_agents (3), episodes (200),
scenario (navigation), algo (madpg_tdec), seed (1), out (runs/launch), namespace ("": the fleet's
namespace; /clock, /tf and /tf_static are then remapped into it, as `tdec graph --namespace` does),
fleets (1: K fleets of world + agents in <namespace>/fleet1..K and one trainer, as `tdec graph --fleets K`).
"""

from argparse import Namespace
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tdec_policy.ros.graph_params import fleet_names, fleet_namespace, graph_parameters, node_key
from tdec_sim.ros.plumbing import CLOCK, TF, TF_STATIC


def nodes(context):
    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context)

    n = int(arg("num_agents"))
    ns = arg("namespace").strip("/")
    fleets = fleet_names(int(arg("fleets")))
    args = Namespace(scenario=arg("scenario"), agents=n, episodes=int(arg("episodes")), algo=arg("algo"),
                     seed=int(arg("seed")), out=Path(arg("out")), episode_length=0, no_record=False, set=[],
                     resume=False, namespace=ns, fleets=len(fleets))
    params = {name: p["ros__parameters"] for name, p in graph_parameters(args).items()}
    spaces = [fleet_namespace(ns, fleet) for fleet in fleets]
    for space in spaces:  # the recorder; `tdec graph` also counts its monitor
        params[node_key(space, "world")]["min_stats_subscribers"] = 1

    def node(package: str, executable: str, space: str, key: str, **kwargs):
        remaps = [(name, f"/{space}{name}") for name in (CLOCK, TF, TF_STATIC)] if space else []
        return Node(package=package, executable=executable, parameters=[params[node_key(space, key)]],
                    remappings=remaps, **kwargs)

    started = [node("tdec_policy", "record", ns, "recorder", name="recorder", namespace=f"/{ns}" if ns else None),
               node("tdec_policy", "trainer", ns, "trainer", name="trainer", namespace=f"/{ns}" if ns else None)]
    for space in spaces:
        started += [node("tdec_policy", "agent", space, f"robot{i}/agent", arguments=["--id", str(i)],
                         namespace=f"{space}/robot{i}".lstrip("/")) for i in range(1, n + 1)]
        started.append(node("tdec_sim", "world", space, "world", name="world",
                            namespace=f"/{space}" if space else None))
    return started


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("num_agents", default_value="3"),
        DeclareLaunchArgument("episodes", default_value="200"),
        DeclareLaunchArgument("scenario", default_value="navigation"),
        DeclareLaunchArgument("algo", default_value="madpg_tdec"),
        DeclareLaunchArgument("seed", default_value="1"),
        DeclareLaunchArgument("out", default_value="runs/launch"),
        DeclareLaunchArgument("namespace", default_value=""),
        DeclareLaunchArgument("fleets", default_value="1"),
        OpaqueFunction(function=nodes),
    ])
