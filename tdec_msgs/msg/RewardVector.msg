# The per-task rewards of one robot for one world step: the paper's R^i_{t+1} = [r_1, ..., r_M]
# (eqs. 36-38). Published by the world on /robot<id>/reward once per step, after the step's
# actions were applied. The reward answers the Action and Observation with the same
# (episode, step): it is r_{t+1} for the transition s_t --a_t--> s_{t+1}.

# stamp: simulated time at the end of the step (the /clock value); frame_id: "robot<id>/base_link".
std_msgs/Header header

# The robot these rewards belong to, 1..N (the <id> of its /robot<id> namespace).
uint32 robot_id

# Episode index, counted from 0 since the world started (or since the last full reset).
uint32 episode

# Index t of the step inside the episode, from 0: the step whose action produced these rewards.
uint32 step

# r_k for k = 1..M, in the order of task_names.
float64[] rewards

# The name of each sub-task, same length and order as rewards (e.g. "target1", "target2").
string[] task_names

# The holistic reward R = sum(rewards); carried so that consumers without task knowledge use it.
float64 total

# True when the robot's action for this step did not arrive in time (lockstep timeout, realtime
# watchdog, forced step) and the world applied a zero action instead: learners must store the
# zero action as the one taken, whatever arrives later.
bool action_missing

# True when this step ended the episode (terminated, or truncated at the episode length).
bool done

# True when the episode ended in a terminal state of the task (no value beyond it: learners do
# not bootstrap); false when it was only cut at the episode length (done and not terminated).
bool terminated
