# Simulation B at a fixed 10 Hz on the latest actions, e.g. for a joystick or a deployed policy.
world:
  ros__parameters:
    scenario: navigation
    num_agents: 3
    seed: 0
    episode_length: 50
    mode: realtime
    rate: 10.0
    watchdog_timeout: 0.5
    marker_period: 0.1
