# Simulation C of the paper: 4 robots chase 4 targets that bounce elastically off the walls.
world:
  ros__parameters:
    scenario: dynamic_targets
    num_agents: 4
    seed: 0
    episode_length: 50
    physics_dt: 0.1
    # Drive: holonomic (the paper's; cmd_vel linear.x, linear.y) or differential (unicycles:
    # cmd_vel linear.x, angular.z, heading in odometry). The limits apply to differential robots.
    drive: holonomic
    max_linear_speed: 1.8
    max_angular_speed: 4.0
    heading_gain: 5.0
    mode: lockstep
    action_timeout: 1.0
    wait_for_agents: true
    min_observation_subscribers: 1
    min_reward_subscribers: 0
    min_stats_subscribers: 0
    max_episodes: 0
    odom_period: 0.02
    marker_period: 0.1
