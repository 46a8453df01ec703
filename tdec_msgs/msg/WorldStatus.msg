# The world's state, published on world/status each time it changes (latched: a late subscriber gets the
# latest changes at once). What tests, monitors and `tdec graph` read to know that the world holds, rather
# than guessing it from a silence.

# stamp: the world's simulated time at the change.
std_msgs/Header header

# waiting (lockstep: agents or required subscribers not matched yet), stepping, held (lockstep: waiting
# for the trainer), inactive (lifecycle: paused), finished (max_episodes done).
string state

# While held: trainer_lag (the trainer is more than max_trainer_lag steps behind) or grant (an on-policy
# trainer's granted share is used up). Empty otherwise.
string held_by

# Steps simulated since the world started, and the (episode, step) of the newest one (-1: none yet),
# whose RewardVectors were the last published.
uint64 steps_done
int64 last_episode
int64 last_step

# The trainer's learned-transition count as the world last heard it, its lag behind the world in steps,
# and the lag at which the world holds (0: flow control off).
uint64 trainer_transitions
int64 trainer_lag
uint64 max_trainer_lag

# Seconds in which the world itself did not run (a loaded CPU, SIGSTOP), over its life: not counted
# against the agents' action timeout.
float64 stalled_seconds
