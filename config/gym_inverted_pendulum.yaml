# MuJoCo InvertedPendulum-v5 (gymnasium) behind gym_sim, learned from theta0 = 0. Nodes read
# their section with
#   ros2 run mcem_ros <node> --ros-args --params-file config/gym_inverted_pendulum.yaml
# `mcem run config/gym_inverted_pendulum.yaml` starts all of them (settings of the run: mcem_run).
# x = [cart position m, pole angle rad, cart velocity m/s, pole angular velocity rad/s],
# u = force on the cart in [-3, 3]; reward 1 per step while the pole is up; the episode ends
# when it falls ('terminated') or after 1000 steps ('time limit'). The controller is linear in
# every observation plus a constant (task gym: features and theta0 = 0 from the env's spaces).
/**:
  ros__parameters:
    task: gym
    env: InvertedPendulum-v5       # every node builds the env's spaces from it
learner:
  ros__parameters:
    # New defaults with the settings measured for this env (docs/results.md, gymnasium):
    # exploration held per episode in mirrored pairs (episode 2k + 1 runs -eps of 2k) with
    # sigma 2 from the zero start (theta0 = 0 gives sigma_relative no scale), adapted by PoWER's
    # variance update within [0.5, 3] sigma0, one horizon T per iteration for all its episodes
    # (their returns compare on equal terms), the last iteration reused, and delta so close to
    # 1 that T is the episode's 1000 steps. The paper's method instead: exploration: step,
    # sigma_adaptation: none, reuse_iterations: 0, shared_horizon: false, metric: phi,
    # absorbing_terminal: false, importance: standard, weighting: return, trust_region: none
    exploration: mirrored
    sigma: [2.0]
    sigma_adaptation: power
    sigma_bounds: [0.5, 3.0]
    shared_horizon: true
    reuse_iterations: 1
    algorithm: mcem
    gamma: 0.998                   # gamma^1000 = 0.14: 500 and 1000 steps survived differ
    delta: 0.99999                 # T ~ (1 - delta) delta^T, mean 1e5 ...
    max_horizon: 1000              # ... capped at the env's 1000 steps: T = 1000 (99 %)
    episodes_per_iteration: 10
    run_seed: 1
controller:
  ros__parameters:
    mode: lockstep
    state_timeout: 2.0
    # theta_bounds: [lo_0, hi_0, ...]: the box every theta must lie in (not set = theta0 +- 10
    # max(|theta0|, sigma0) = +-20 here, from theta0 = 0 and sigma 2);
    # max_theta_step: the largest change from the last accepted theta. See docs/security.md
gym_sim:
  ros__parameters:
    mode: lockstep
    max_steps: 1000                # the env's own limit
recorder:
  ros__parameters:
    chunk_kib: 256
mcem_run:
  ros__parameters:
    iterations: 30                 # 300 episodes
    # value of each deterministic theta: its survival, the return of 5 runs of 1000 steps
    evaluation: {runs: 5, horizon: 1000, gamma: 1.0}
    model_params: [env, env_kwargs, max_steps]
