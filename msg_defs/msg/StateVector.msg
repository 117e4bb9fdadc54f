# The observed state x of one system at one instant (published on `state`).
# Published by a simulator, a state estimator or a robot driver.

# stamp: time the state was measured (sim time in lockstep mode); frame_id: free text
# naming the system, e.g. "robba". A reward for this state carries the same stamp.
std_msgs/Header header

# run_id: identity of the learning run this message belongs to (created by the learner, kept
# in its checkpoint). Nodes act only on their own run's messages; empty = not scoped to a run
# (e.g. a robot driver that does not know about runs).
string run_id

# x: the state vector in the task's units (SI, REP 103, except Robba's angles), length fixed per task
# (2-D MDP: [x1, x2]; helicopter: 12 observations; Robba: [tilt deg, tilt rate deg/s,
# linear velocity m/s, position m]).
float64[] x

# terminal: true when this state ends the episode (crash, fall, goal reached when the
# goal is configured as terminal). No command is applied after a terminal state.
bool terminal

# reason: why the state is terminal ("crash: |vel| > 5 m/s", "fallen", "goal"); empty otherwise.
string reason
