# An episode assignment from the learner to one controller (published on `policy`,
# reliable + transient_local so a late-joining controller gets the latest).

# stamp: time of publication.
std_msgs/Header header

# run_id: identity of the learning run this message belongs to (created by the learner, kept
# in its checkpoint). Nodes act only on their own run's messages; empty = not scoped to a run
# (e.g. a robot driver that does not know about runs).
string run_id

# iteration: EM iteration the parameters belong to.
uint32 iteration

# episode_id: the episode the controller must run next with these parameters.
uint64 episode_id

# horizon: sampled horizon T: run steps t = 0..T (T + 1 commands) unless terminal first.
uint32 horizon

# run_seed: seed of the run; the controller derives the episode's exploration stream
# from (run_seed, episode_id), so runs are reproducible.
uint64 run_seed

# theta: controller parameters, concatenation of the output blocks theta_j (eq 17).
float64[] theta

# sigma: exploration standard deviation per parameter (same length as theta), >= 0.
# All zero means the deterministic policy (evaluation).
float64[] sigma

# block_sizes: number of parameters of each output block, in output order; sums to len(theta).
uint32[] block_sizes

# algorithm: "mcem" or "power" (informational).
string algorithm

# exploration: how the controller draws eps: "step" (fresh every step, eq 17), "episode"
# (drawn once at the episode start and held; parameter-space exploration) or "mirrored" (held,
# in antithetic pairs: episode 2k + 1 runs -eps of episode 2k, drawn from episode 2k's stream).
string exploration

# sigma_factor: with exploration held per episode, the lower-triangular Cholesky factor L of a
# full exploration covariance Sigma = L L^T, its lower triangle row by row (n (n + 1) / 2 values,
# n = len(theta)); the controller draws eps = L z from the episode's stream (z the values the
# diagonal draw scales by sigma; sigma = sqrt(diag Sigma)). Empty = diagonal, Sigma = diag(sigma^2).
float64[] sigma_factor
