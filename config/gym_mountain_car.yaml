# gymnasium's classic-control MountainCarContinuous-v0 (no MuJoCo) behind gym_sim, learned from
# theta0 = 0. Nodes read their section with
#   ros2 run mcem_ros <node> --ros-args --params-file config/gym_mountain_car.yaml
# `mcem run config/gym_mountain_car.yaml` starts all of them (settings of the run: mcem_run).
# x = [position, velocity], u = force in [-1, 1]; reward -0.1 u^2 per step and +100 on reaching
# the flag at position 0.45 ('terminated'), at most 999 steps ('time limit'). A linear policy
# solves it by pushing with the velocity (gymnasium calls a return of 90 solved).
/**:
  ros__parameters:
    task: gym
    env: MountainCarContinuous-v0
learner:
  ros__parameters:
    # The paper's method, which measured best here (docs/results.md, gymnasium: 5/5 seeds at a
    # return >= 90 within 10-80 episodes, the new defaults 0/5 within 100): eps fresh each step
    # (eq 17) with a fixed sigma 2 from the zero start, no reuse, the paper's W_it, one T per
    # episode. The rewards are made >= 0 by clipping (max(r, 0)): the flag's reward remains,
    # a rare event as in the paper's 2-D MDP.
    exploration: step
    sigma: [2.0]
    sigma_adaptation: none
    reuse_iterations: 0
    importance: standard
    metric: phi
    absorbing_terminal: false
    shared_horizon: false
    reward_transform: clip
    algorithm: mcem
    gamma: 0.998
    delta: 0.999
    max_horizon: 999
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
recorder:
  ros__parameters:
    chunk_kib: 256
mcem_run:
  ros__parameters:
    iterations: 10
    # value of each deterministic theta: the env's return over 999 steps (5 runs)
    evaluation: {runs: 5, horizon: 999, gamma: 1.0}
    model_params: [env, env_kwargs, max_steps]
