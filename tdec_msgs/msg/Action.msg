# The action a^i_t one robot took, published by its agent on /robot<id>/action. The world applies
# it; the peers and the trainer see exactly what was taken (exploration noise included).

# stamp: the sim time of the observation it answers; frame_id: "robot<id>/base_link".
std_msgs/Header header

# The acting robot, 1..N.
uint32 robot_id

# Episode and step index of the Observation this action answers.
uint32 episode
uint32 step

# Continuous worlds: force in x and in y, each in [-1, 1].
# Discrete worlds: one element, the action index as a float (e.g. 0..4 for the grid).
# A sample of an on-policy learner's Gaussian (weights with action_std) is sent unclipped: the
# world clips it to [-1, 1] and counts it as clipped, and the trainer learns from the sample.
float32[] data

# Version of the actor weights that chose it (0: initial or checkpoint weights).
uint64 policy_version

# log pi(data | observation) of the Gaussian the agent sampled data from (weights with action_std,
# explore:=true), summed over the action's elements; NaN when data is not such a sample (a greedy,
# a checkpoint's or an off-policy learner's clipped-noise action). On-policy trainers learn only
# from actions whose log-probability matches their current policy's.
float32 log_prob
