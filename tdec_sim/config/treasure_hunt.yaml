# Simulation A of the paper: 2 agents, 2 treasures on a 6x6 grid, 20-step episodes.
# Actions are one-element arrays holding the index 0 up, 1 down, 2 left, 3 right, 4 wait.
world:
  ros__parameters:
    scenario: treasure_hunt
    seed: 0
    episode_length: 20
    mode: lockstep
    action_timeout: 1.0
    wait_for_agents: true
    min_observation_subscribers: 1
    min_reward_subscribers: 0
    min_stats_subscribers: 0
    max_episodes: 0
    odom_period: 0.02
    marker_period: 0.1
