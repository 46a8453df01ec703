# Simulation B of the paper: 3 robots, 3 static targets, 50-step episodes, lockstep with agents.
# `ros2 run tdec_sim world --ros-args --params-file <this file>`
world:
  ros__parameters:
    scenario: navigation
    num_agents: 3
    seed: 0
    episode_length: 50
    physics_dt: 0.1
    mode: lockstep
    action_timeout: 1.0
    wait_for_agents: true
    min_observation_subscribers: 1
    min_reward_subscribers: 0
    min_stats_subscribers: 0
    max_episodes: 0
    odom_period: 0.02
    marker_period: 0.1
