# Actor parameters the trainer sends one robot's agent, on /robot<id>/actor_weights
# (reliable, transient_local, depth 1: a late or restarted agent receives the latest at once).
# A receiver checks names, shapes, finiteness and that version increases before using them.

# stamp: sim time when the weights were published.
std_msgs/Header header

# The robot whose actor these are, 1..N.
uint32 robot_id

# Strictly increasing version: the trainer's update count when the weights were taken.
uint64 version

# Algorithm that trained them (e.g. "madpg_tdec") and the architecture, so that a receiver
# can build the network: observation size, action size, hidden layer widths.
string algo
uint32 obs_dim
uint32 act_dim
uint32[] hidden_sizes

# Standard deviation of the Gaussian exploration noise the agent adds when exploring (the
# trainer's decaying schedule); agents with exploration off ignore it.
float32 exploration_sigma

# On-policy learners (mappo, mappo_tdec): the standard deviation of the policy's Gaussian per action
# element. An exploring agent sends mean + action_std * N(0, 1), unclipped, with its log-probability
# (Action.log_prob); exploration_sigma is then 0. Empty: the clipped exploration_sigma noise above.
float32[] action_std

# The actor reads its observation with the targets and peers sorted by distance (mappo's
# EgocentricOrder): targets start, target count, target velocities start (-1: none), peers start,
# peer count. Empty: the world's order.
int32[] input_order

# The parameters, in state-dict order.
tdec_msgs/Tensor[] tensors
