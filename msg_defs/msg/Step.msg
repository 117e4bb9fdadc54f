# One control step of an episode as the controller executed it (published on `steps`).

# stamp: stamp of the state x_t the step used (joins with `reward`).
std_msgs/Header header

# run_id: identity of the learning run this message belongs to (created by the learner, kept
# in its checkpoint). Nodes act only on their own run's messages; empty = not scoped to a run
# (e.g. a robot driver that does not know about runs).
string run_id

# episode_id: id of the episode (assigned by the learner, unique over a run).
uint64 episode_id

# iteration: EM iteration whose policy produced the step.
uint32 iteration

# t: step index within the episode, 0-based; an episode with horizon T has t = 0..T.
uint32 t

# x: observed state x_t (same units as StateVector.x).
float64[] x

# phi: feature vector phi(x_t), the concatenation of all output blocks phi_j(x_t);
# its length equals the length of theta.
float64[] phi

# eps: exploration noise eps_t drawn for this step, same length as theta (eq 17).
float64[] eps

# u_raw: (theta + eps)^T phi per output, before saturation (needed for importance weights).
float64[] u_raw

# u_applied: the action actually sent on `command`, after saturation.
float64[] u_applied
