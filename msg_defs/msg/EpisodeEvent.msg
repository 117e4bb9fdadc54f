# Start, end or abort of an episode (published on `episode` by the controller).

uint8 START=0
uint8 END=1
uint8 ABORT=2

# stamp: time of the event.
std_msgs/Header header

# run_id: identity of the learning run this message belongs to (created by the learner, kept
# in its checkpoint). Nodes act only on their own run's messages; empty = not scoped to a run
# (e.g. a robot driver that does not know about runs).
string run_id

# event: one of START, END, ABORT.
uint8 event

# episode_id: the episode the event belongs to.
uint64 episode_id

# iteration: EM iteration of the policy the episode runs.
uint32 iteration

# horizon: the sampled horizon T (the episode runs steps t = 0..T unless terminal first).
uint32 horizon

# steps: number of steps executed so far (END/ABORT: total steps published on `steps`).
uint32 steps

# terminal: END only: true when the episode stopped early on a terminal state.
bool terminal

# worker: fully qualified namespace of the controller that ran the episode.
string worker

# reason: ABORT: why (watchdog timeout, estop, non-finite state, reset failed, shutdown);
# END: "horizon" or the terminal state's reason.
string reason
