# RL-Competition helicopter hover (paper section 5). Nodes read their section with
#   ros2 run mcem_ros <node> --ros-args --params-file config/helicopter.yaml
# `mcem run config/helicopter.yaml` starts all of them (settings of the run itself: mcem_run).
/**:
  ros__parameters:
    task: helicopter
learner:
  ros__parameters:
    # New defaults with the helicopter's settings (docs/results.md, the experiment's "MCEM
    # (new defaults)" row): eps fresh every step (eq 17) with the paper's W = phi phi^T /
    # phi^T phi and no reuse, sigma_k = sigma_relative * |theta0_k| adapted by PoWER's variance
    # update within [0.1, 3] sigma0, rank utilities and the ESS-bounded step (the package
    # defaults), gamma 0.99 / delta 0.995 for a 6000-step hover. The paper's method instead:
    # sigma: [0.01], sigma_adaptation: none, absorbing_terminal: false, weighting: return,
    # trust_region: none, gamma: 0.95, delta: 0.99
    exploration: step
    metric: phi
    # sigma_relative 0.01 for this task (by measurement: larger steps make the tuned
    # competition controller worse; 0.01 x |theta0| flew every learning episode crash-free)
    sigma_relative: 0.01
    sigma_adaptation: power
    reuse_iterations: 0
    algorithm: mcem          # mcem | power
    gamma: 0.99
    delta: 0.995             # MCEM: T ~ (1 - delta) delta^T
    horizon: 50              # PoWER: fixed H (the paper's tuned value)
    max_horizon: 6000        # the competition's episode length caps a sampled T
    # theta0 = mcem_ros.models.helicopter.competition_theta(): the hand-tuned competition
    # controller (eqs 27-30) in the order of the feature blocks; aileron [y err, v, qx, trim],
    # elevator [x err, u, qy, trim], rudder [qz], collective [z err, w, trim]
    theta0: [-0.0196, -0.0367, -0.7475, 0.02,
             -0.0185, -0.0322, 0.7904, 0.0,
             -0.1969,
             0.0513, 0.1348, 0.23]
    episodes_per_iteration: 100
    run_seed: 1
controller:
  ros__parameters:
    mode: lockstep           # lockstep (sim time) | realtime (wall timer at rate_hz)
    rate_hz: 10.0            # 0.1 s control period
    u_low: [-1.0, -1.0, -1.0, -1.0]    # aileron, elevator, rudder, collective
    u_high: [1.0, 1.0, 1.0, 1.0]
    state_timeout: 2.0
    # theta_bounds: [lo_0, hi_0, lo_1, hi_1, ...]: the box every assignment's theta must lie in
    # (the learner's updates too: mcem run gives it this value); not set = theta0 +- 10
    # max(|theta0|, sigma0). On a robot, set the box you have checked. max_theta_step: the
    # largest change from the last accepted theta (not set = no limit). See docs/security.md
helicopter_sim:
  ros__parameters:
    mode: lockstep
    noise: true
    wind_n: 0.0              # m/s
    wind_e: 0.0
    max_steps: 6000
recorder:
  ros__parameters:
    chunk_kib: 256
mcem_run:
  ros__parameters:
    iterations: 10
    # value of each deterministic theta: 10 runs of 6000 steps, gamma 0.95, eq-31 reward
    evaluation: {runs: 10, horizon: 6000, gamma: 0.95}
    model_params: [noise]    # sim parameters passed to the batch model of the evaluation
