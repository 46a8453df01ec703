"""The tdec training graph for a full ROS 2 Jazzy install: `ros2 launch tdec_policy graph.launch.py`.

world + N agents + trainer + recorder, the same processes `tdec graph` starts (which is what
runs where the `launch` package is not installable). Arguments: num_agents (3), episodes (200),
scenario (navigation), algo (madpg_tdec), out (runs/launch).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def nodes(context):
    n = int(LaunchConfiguration("num_agents").perform(context))
    scenario = LaunchConfiguration("scenario").perform(context)
    episodes = int(LaunchConfiguration("episodes").perform(context))
    out = LaunchConfiguration("out").perform(context)
    world = {"scenario": scenario, "num_agents": n, "mode": "lockstep", "max_episodes": episodes,
             "min_observation_subscribers": 3, "min_reward_subscribers": 2, "odom_period": 0.02}
    trainer = {"scenario": scenario, "num_agents": n, "algo": LaunchConfiguration("algo").perform(context),
               "episodes": episodes, "checkpoint_dir": f"{out}/checkpoints"}
    agents = [Node(package="tdec_policy", executable="agent", arguments=["--id", str(i)], namespace=f"robot{i}",
                   parameters=[{"num_agents": n, "explore": True}]) for i in range(1, n + 1)]
    return [
        Node(package="tdec_policy", executable="record", name="recorder", parameters=[{"output": f"{out}/bag"}]),
        Node(package="tdec_policy", executable="trainer", parameters=[trainer]),
        *agents,
        Node(package="tdec_sim", executable="world", parameters=[world]),
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("num_agents", default_value="3"),
        DeclareLaunchArgument("episodes", default_value="200"),
        DeclareLaunchArgument("scenario", default_value="navigation"),
        DeclareLaunchArgument("algo", default_value="madpg_tdec"),
        DeclareLaunchArgument("out", default_value="runs/launch"),
        OpaqueFunction(function=nodes),
    ])
