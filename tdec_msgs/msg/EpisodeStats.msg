# Summary of one finished episode, published by the world on /world/episode_stats.

# stamp: sim time when the episode ended.
std_msgs/Header header

# Episode index and the number of steps it lasted.
uint32 episode
uint32 steps

# Return per sub-task, summed over steps and over robots, in the order of task_names.
float64[] task_returns
string[] task_names

# Holistic return: sum of task_returns.
float64 holistic_return

# The scenario's success criterion held at the episode's end (see the README).
bool success

# Robot-robot collision contacts counted over the episode.
uint32 collisions

# Robot-steps that ran on a zero action because the robot's action was missing (lockstep
# timeout, realtime watchdog or forced service step) and actions rejected as invalid.
uint32 missing_actions
uint32 rejected_actions

# The world's publishes that failed since it started, per topic (counted, logged, skipped: the world
# goes on; see the README's QoS section). Empty when none failed.
string[] publish_failure_topics
uint64[] publish_failures
