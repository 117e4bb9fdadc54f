# Learning reward for one state (published on `reward`).

# stamp: equal to the stamp of the StateVector the reward belongs to (the join key).
std_msgs/Header header

# run_id: identity of the learning run this message belongs to (created by the learner, kept
# in its checkpoint). Nodes act only on their own run's messages; empty = not scoped to a run
# (e.g. a robot driver that does not know about runs).
string run_id

# reward: r_t >= 0, the task's learning reward for that state (treated as a probability
# by the EM model; negative values are rejected by the learner).
float64 reward

# native: the task's own reward for reporting (e.g. the helicopter competition reward,
# which is negative); NaN when the task has none.
float64 native
