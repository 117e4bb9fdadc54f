# The action applied to the system (published on `command`), after saturation.

# stamp: the stamp of the state this command answers (lockstep) or the time the
# command was computed (realtime).
std_msgs/Header header

# run_id: identity of the learning run this message belongs to (created by the learner, kept
# in its checkpoint). Nodes act only on their own run's messages; empty = not scoped to a run
# (e.g. a robot driver that does not know about runs).
string run_id

# u: action vector, length = number of outputs of the task, within the configured
# limits (helicopter: [aileron, elevator, rudder, collective] in [-1, 1];
# Robba: motor voltage in V within [-12, 12]; 2-D MDP: scalar force).
float64[] u

# safe: true when this is the safe command (watchdog, estop, invalid state), not a policy action.
bool safe
