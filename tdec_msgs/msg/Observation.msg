# The local observation s^i_t of one robot, published by the world on /robot<id>/observation.
# The agent answers it with an Action carrying the same (episode, step).

# stamp: simulated time of the observation; frame_id: "robot<id>/odom".
std_msgs/Header header

# The observing robot, 1..N.
uint32 robot_id

# Episode index, from 0.
uint32 episode

# Step index t inside the episode: 0 right after a reset, T after the last step.
uint32 step

# The observation vector; its layout is the scenario's (see the README's scenario table).
float32[] data

# True when s_t is the last observation of the episode: no action is expected for it.
bool done
