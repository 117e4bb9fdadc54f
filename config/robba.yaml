# Robba, the two-wheeled self-balancing robot (paper section 5). Nodes read their section with
#   ros2 run mcem_ros <node> --ros-args --params-file config/robba.yaml
# `mcem run config/robba.yaml` starts all of them (settings of the run itself: mcem_run).
# The controller sees what the real robot would give it: robba_sim publishes imu and
# joint_states only, tilt_estimator fuses them (Kalman filter) into `state`. Physical
# parameters: config/robba_model.yaml (robba_sim's params_file defaults to it).
# State units (eq 32): [tilt deg, tilt rate deg/s, linear velocity m/s, position m].
/**:
  ros__parameters:
    task: robba
learner:
  ros__parameters:
    # New defaults (mcem_ros/settings.py, measured in docs/results.md): exploration held per
    # episode, sigma_k = sigma_relative * |theta0_k| adapted by PoWER's variance update within
    # [0.1, 3] sigma0, episodes of the last 2 iterations reused with parameter-space weights.
    # The paper's method instead: exploration: step, sigma: [0.1], sigma_adaptation: none,
    # reuse_iterations: 0, metric: phi, absorbing_terminal: false, importance: standard
    exploration: episode
    sigma_relative: 0.5
    sigma_adaptation: power
    reuse_iterations: 2
    algorithm: mcem
    gamma: 0.99
    delta: 0.992             # MCEM: T ~ (1 - delta) delta^T (paper)
    horizon: 200             # PoWER only
    max_horizon: 0
    theta0: [1.0, 0.1, 16.0, 2.0]   # hand-tuned start gain, u = theta . x in V (robba.HAND_TUNED_THETA)
    episodes_per_iteration: 20      # paper
    run_seed: 1
controller:
  ros__parameters:
    mode: lockstep           # realtime on the robot
    rate_hz: 50.0            # 0.02 s control period
    u_low: [-12.0]           # motor voltage (V)
    u_high: [12.0]
    state_timeout: 2.0
    # theta_bounds: [lo_0, hi_0, lo_1, hi_1, ...]: the box every assignment's theta must lie in
    # (the learner's updates too: mcem run gives it this value); not set = theta0 +- 10
    # max(|theta0|, sigma0). On a robot, set the box you have checked. max_theta_step: the
    # largest change from the last accepted theta (not set = no limit). See docs/security.md
robba_sim:
  ros__parameters:
    mode: lockstep
    # true: the sim publishes the true state (learning in simulation). With the estimator in
    # the loop, as on the robot: --set robba_sim.publish_state=false
    #   --set 'mcem_run.extra_nodes=[tilt_estimator]'
    publish_state: true
    publish_sensors: true
    wheel_joints: [left_wheel_joint, right_wheel_joint]
tilt_estimator:
  ros__parameters:
    wheel_joints: [left_wheel_joint, right_wheel_joint]
    fall_angle: 40.0         # deg; below the model's 45 deg so the estimate (which lags in a
                             # fall) declares it while the simulated robot falls to the floor
    dt: 0.02
    sensor_qos: reliable     # lockstep needs every sample; a robot driver: sensor_data
    joint_wait: 0.5          # s; pair each imu sample with the encoders of its stamp
    q_angle: 0.001           # Kalman filter (deg units), common starting values
    q_bias: 0.003
    r_angle: 0.03
    wheel_radius: 0.06
    encoder_ppr: 64
recorder:
  ros__parameters:
    chunk_kib: 256
mcem_run:
  ros__parameters:
    iterations: 15
    extra_nodes: []          # [tilt_estimator] when robba_sim.publish_state is false
    # value of each deterministic theta: 5 runs of 200 steps, gamma 0.99 (paper); on the
    # batch model with the true state (no estimator)
    evaluation: {runs: 5, horizon: 200, gamma: 0.99}
    model_params: []         # robba_model.yaml's values are the RobbaParams defaults
