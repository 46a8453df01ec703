# Progress of the trainer, published on /trainer/stats after each training round.

# stamp: the trainer's ROS time at publication: wall time, or /clock under use_sim_time.
std_msgs/Header header

# Algorithm trained (e.g. "madpg_tdec", "madpg", "mappo_tdec").
string algo

# Gradient updates done, complete transitions stored, and the replay buffer's fill.
uint64 updates
uint64 transitions
uint64 buffer_size

# Updates per stored transition achieved so far (the parameter sets the target).
float64 update_to_data

# Transitions the trainer could not assemble: a step whose observation, action or reward of
# some robot never arrived (missing), or arrived for a step it did not expect (misaligned).
uint64 missing_transitions
uint64 misaligned_messages

# Steps before the first transition the trainer assembled that it could not complete: what was
# published before it joined (a trainer started after the world, or restarted). Not counted as missing.
uint64 skipped_at_join

# On-policy learners (mappo, mappo_tdec): assembled transitions not learned from, because some robot's
# action was not a sample of the current policy (an older weights version, a greedy or zero-filled
# action, a log-probability that does not match). After each update, the steps the world took
# before every agent had the new weights are dropped so. Learned from: transitions - off_policy_dropped.
uint64 off_policy_dropped

# On-policy learners: updates made without the rest of this fleet's granted share of the rollout (the fleet
# sent nothing for share_timeout seconds, or the rollout store was full).
uint64 short_updates

# Mean critic loss per sub-task (one entry for madpg), and the actor loss, of the last round.
float64[] critic_losses
float64 actor_loss

# Latest episode's return per sub-task (summed over robots) and their names.
float64[] task_returns
string[] task_names

# Version of the actor weights most recently published.
uint64 weights_version

# The trainer's publishes that failed since it started, per topic (counted, logged, skipped).
string[] publish_failure_topics
uint64[] publish_failures
