# RL-Competition helicopter hover (paper section 5). Nodes read their section with
#   ros2 run mcem_ros <node> --ros-args --params-file config/helicopter.yaml
# `mcem run config/helicopter.yaml` starts all of them (settings of the run itself: mcem_run).
/**:
  ros__parameters:
    task: helicopter
learner:
  ros__parameters:
    algorithm: mcem          # mcem | power
    gamma: 0.95
    delta: 0.99              # MCEM: T ~ (1 - delta) delta^T
    horizon: 50              # PoWER: fixed H (the paper's tuned value)
    max_horizon: 6000        # the competition's episode length caps a sampled T
    # theta0 = mcem_ros.models.helicopter.competition_theta(): the hand-tuned competition
    # controller (eqs 27-30) in the order of the feature blocks; aileron [y err, v, qx, trim],
    # elevator [x err, u, qy, trim], rudder [qz], collective [z err, w, trim]
    theta0: [-0.0196, -0.0367, -0.7475, 0.02,
             -0.0185, -0.0322, 0.7904, 0.0,
             -0.1969,
             0.0513, 0.1348, 0.23]
    # sigma_eps: the paper gives no value ("the same exploration noise in both algorithms")
    # and reports no crash. 0.01 (about half the smallest |theta| of the position/velocity
    # gains) flew 50 of 50 noisy 6000-step episodes of the competition controller crash-free;
    # 0.05 already crashed one.
    sigma: [0.01]
    episodes_per_iteration: 100
    run_seed: 1
    reuse_iterations: 0
controller:
  ros__parameters:
    mode: lockstep           # lockstep (sim time) | realtime (wall timer at rate_hz)
    rate_hz: 10.0            # 0.1 s control period
    u_low: [-1.0, -1.0, -1.0, -1.0]    # aileron, elevator, rudder, collective
    u_high: [1.0, 1.0, 1.0, 1.0]
    state_timeout: 2.0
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
