# A robot of your own: copy this file, fill in your robot's numbers, then
#   mcem check-driver my_robot.yaml [--ns /my_robot]     # is the driver up to the contract?
#   mcem run my_robot.yaml [--ns /my_robot]              # learn (the driver runs on its own)
# The contract your driver keeps (topics, stamps, rewards, QoS) is docs/robot.md. Every field
# below is checked before anything starts; a bad one is named with its allowed range.
/**:
  ros__parameters:
    task: custom             # no model, no simulator: everything comes from this file
    obs_dim: 4               # length of state.x your driver publishes (1..10000)
    # one string per output (command value): the observation indices that output depends on,
    # 'const' appends a constant feature 1. u_j = (theta_j + eps_j) . phi_j(x)
    features: ["0 1 2 3"]
learner:
  ros__parameters:
    # start parameters, one per feature of all outputs together (here 4). Zero is a fine start
    # when sigma is set: exploration comes from sigma alone
    theta0: [0.0, 0.0, 0.0, 0.0]
    # exploration std per parameter (one value = all), in units of command per unit of feature.
    # Required when theta0 is all zero; otherwise you may give sigma_relative instead
    # (sigma_k = sigma_relative * |theta0_k|), e.g. sigma_relative: 0.5
    sigma: [1.0]
    gamma: 0.99              # discount factor, in [0, 1) and below delta
    delta: 0.995             # horizon T ~ (1 - delta) delta^T: mean episode length ~ 1/(1 - delta) steps; in (0, 1)
    max_horizon: 1000        # cap on an episode's length in steps (0 = none); keep it within what the robot can do at once
    episodes_per_iteration: 20   # episodes per EM update
    run_seed: 1              # seed of the exploration (with the episode id): the same seed explores the same way
    max_unusable: 20         # stop the run after this many aborted or unusable episodes in a row
    # rewards must be >= 0 (the EM treats them as probabilities); a reward of your own that can be
    # negative needs a transform: reward_transform: exp (exp(scale r)), shift or clip
    reward_transform: none
controller:
  ros__parameters:
    mode: realtime           # realtime: act on a wall timer at rate_hz (a robot); lockstep: one command per state (a simulator)
    rate_hz: 50.0            # control rate in Hz (0.1..2000): the rate your driver publishes state
    u_low: [-1.0]            # lowest command per output (saturation); one value per features entry
    u_high: [1.0]            # highest command per output
    safe_command: [0.0]      # held when no episode runs, on a stale state and on estop; within [u_low, u_high]
    state_timeout: 0.5       # no new state for this long [s]: safe command, episode aborted
    reset_timeout: 30.0      # the driver's reset must answer within this long [s]
    state_qos: reliable      # sensor_data if your driver publishes state best effort
mcem_run:
  ros__parameters:
    driver: external         # start no simulator: wait for your driver (or pass --driver external)
    driver_timeout: 60.0     # how long `mcem run` waits for the driver's topics and reset service [s]
    iterations: 15           # EM iterations of the run (--iterations N overrides)
    reward_node: false       # false: your driver publishes `reward` on every state, the reset state included
    # your driver's own names, if they differ from the contract's (relative names are resolved in
    # the worker's namespace, --ns or each of workers)
    remap: {}                # e.g. {state: obs, command: cmd_vel_in, reset: start_episode}
    # several robots, each with its driver in its own namespace (or --workers /robot1,/robot2)
    # workers: [/robot1, /robot2]
