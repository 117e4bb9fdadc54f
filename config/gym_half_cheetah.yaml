# MuJoCo HalfCheetah-v5 (gymnasium) behind gym_sim, learned from theta0 = 0: a task with a
# 108-parameter linear policy (17 observations plus a constant for each of 6 torques), ARS's
# threshold a return of 3000 over 1000 steps (Mania et al. 2018). Nodes read their section with
#   ros2 run mcem_ros <node> --ros-args --params-file config/gym_half_cheetah.yaml
# `mcem run config/gym_half_cheetah.yaml` starts all of them (settings of the run: mcem_run).
# x = 17 joint positions and velocities (the x position is not observed), u = 6 joint torques
# in [-1, 1]; reward the forward speed minus 0.1 |u|^2 per step; 1000 steps, no other end.
/**:
  ros__parameters:
    task: gym
    env: HalfCheetah-v5
learner:
  ros__parameters:
    # New defaults with the gym settings of config/gym_inverted_pendulum.yaml; sigma 1 for
    # torques in [-1, 1]; the rewards are made >= 0 by clipping (max(r, 0): forward progress
    # counts, going backwards counts as standing still)
    exploration: mirrored
    sigma: [1.0]
    sigma_adaptation: power
    sigma_bounds: [0.5, 3.0]
    shared_horizon: true
    reuse_iterations: 1
    reward_transform: clip
    algorithm: mcem
    gamma: 0.998
    delta: 0.99999                 # T = the episode's 1000 steps (99 %)
    max_horizon: 1000
    episodes_per_iteration: 10
    run_seed: 1
controller:
  ros__parameters:
    mode: lockstep
    state_timeout: 2.0
    # theta_bounds: [lo_0, hi_0, ...]: the box every theta must lie in (not set = theta0 +- 10
    # max(|theta0|, sigma0) = +-10 here, from theta0 = 0 and sigma 1);
    # max_theta_step: the largest change from the last accepted theta. See docs/security.md
gym_sim:
  ros__parameters:
    mode: lockstep
recorder:
  ros__parameters:
    chunk_kib: 256
mcem_run:
  ros__parameters:
    iterations: 30                 # 300 episodes
    # value of each deterministic theta: the env's return of 5 runs of 1000 steps
    evaluation: {runs: 5, horizon: 1000, gamma: 1.0}
    model_params: [env, env_kwargs, max_steps]
