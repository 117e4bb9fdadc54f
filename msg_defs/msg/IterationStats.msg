# Statistics of one finished EM iteration (published on `stats` by the learner).

# stamp: time the update finished.
std_msgs/Header header

# run_id: identity of the learning run this message belongs to (created by the learner, kept
# in its checkpoint). Nodes act only on their own run's messages; empty = not scoped to a run
# (e.g. a robot driver that does not know about runs).
string run_id

# iteration: the iteration that was just completed (0-based).
uint32 iteration

# episodes: number of fresh episodes used in the update.
uint32 episodes

# reused: number of older episodes reused by importance sampling.
uint32 reused

# dropped: episodes dropped during the iteration (incomplete or malformed).
uint32 dropped

# mean_return: mean undiscounted sum of learning rewards of the fresh episodes.
float64 mean_return

# mean_discounted_return: mean of sum_t gamma^t r_t of the fresh episodes.
float64 mean_discounted_return

# ess: effective sample size (sum w)^2 / sum w^2 of the importance weights (= episodes without reuse).
float64 ess

# theta_old: parameters the iteration's episodes were sampled with.
float64[] theta_old

# theta: parameters after the update (eq 23).
float64[] theta

# sigma: exploration standard deviation used for the next iteration.
float64[] sigma

# updated: false when the update kept theta (degenerate batch); reason says why.
bool updated

# reason: empty on a normal update, otherwise why theta was kept.
string reason

# clipped: the update's theta (or sigma) was clipped to the learner's theta_bounds /
# max_theta_step (the box the controllers also enforce).
bool clipped

# sigma_condition: condition number of the next iteration's exploration covariance Sigma
# (sigma above is sqrt(diag Sigma)); with a diagonal Sigma (max sigma / min sigma)^2; inf when
# some parameter is not explored.
float64 sigma_condition
