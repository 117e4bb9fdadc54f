# Learning reward for one state (published on `reward`).

# stamp: equal to the stamp of the StateVector the reward belongs to (the join key).
std_msgs/Header header

# reward: r_t >= 0, the task's learning reward for that state (treated as a probability
# by the EM model; negative values are rejected by the learner).
float64 reward

# native: the task's own reward for reporting (e.g. the helicopter competition reward,
# which is negative); NaN when the task has none.
float64 native
