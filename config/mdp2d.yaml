# The paper's 2-D MDP (section 5). Nodes read their section with
#   ros2 run mcem_ros <node> --ros-args --params-file config/mdp2d.yaml
# `mcem run config/mdp2d.yaml` starts all of them (settings of the run itself: mcem_run).
/**:
  ros__parameters:
    task: mdp2d
learner:
  ros__parameters:
    # New defaults (mcem_ros/settings.py, measured in docs/results.md): exploration held per
    # episode, sigma_k = sigma_relative * |theta0_k| adapted by PoWER's variance update within
    # [0.1, 3] sigma0, episodes of the last 2 iterations reused with parameter-space weights.
    # The paper's method instead: exploration: step, sigma: [0.5], sigma_adaptation: none,
    # reuse_iterations: 0, metric: phi, absorbing_terminal: false, importance: standard
    exploration: episode
    sigma_relative: 0.5
    sigma_adaptation: power
    reuse_iterations: 2
    algorithm: mcem          # mcem | power
    gamma: 0.95
    delta: 0.99              # MCEM: T ~ (1 - delta) delta^T
    horizon: 80              # PoWER: fixed H
    max_horizon: 0           # no cap on T
    episodes_per_iteration: 50
    theta0: [5.0, -1.0]
    run_seed: 1
controller:
  ros__parameters:
    mode: lockstep           # lockstep (sim time) | realtime (wall timer at rate_hz)
    rate_hz: 100.0
    state_timeout: 2.0
    # theta_bounds: [lo_0, hi_0, lo_1, hi_1, ...]: the box every assignment's theta must lie in
    # (the learner's updates too: mcem run gives it this value); not set = theta0 +- 10
    # max(|theta0|, sigma0). On a robot, set the box you have checked. max_theta_step: the
    # largest change from the last accepted theta (not set = no limit). See docs/security.md
mdp2d_sim:
  ros__parameters:
    mode: lockstep
    goal_terminates: false
    sigma_kappa: 0.02
recorder:
  ros__parameters:
    chunk_kib: 256
mcem_run:
  ros__parameters:
    iterations: 15
    # value of each deterministic theta: 500 runs of 300 steps, gamma 0.95 (paper section 5)
    evaluation: {runs: 500, horizon: 300, gamma: 0.95}
    model_params: [goal_terminates, sigma_kappa]
