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

# The parameters, in state-dict order.
tdec_msgs/Tensor[] tensors
