# Simulation B at a fixed 10 Hz on the latest actions, e.g. for a joystick or a deployed policy.
world:
  ros__parameters:
    scenario: navigation
    num_agents: 3
    seed: 0
    episode_length: 50
    # Drive: holonomic (the paper's; cmd_vel linear.x, linear.y) or differential (unicycles:
    # cmd_vel linear.x, angular.z, heading in odometry). The limits apply to differential robots.
    drive: holonomic
    max_linear_speed: 1.8
    max_angular_speed: 4.0
    heading_gain: 5.0
    mode: realtime
    rate: 10.0
    watchdog_timeout: 0.5
    marker_period: 0.1
