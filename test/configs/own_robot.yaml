# The cart of test/own_driver.py as a robot of its own: x = [position, velocity], u = force.
/**:
  ros__parameters:
    task: custom
    obs_dim: 2
    features: ["0 1"]
learner:
  ros__parameters:
    theta0: [0.0, 0.0]
    sigma: [2.0]
    gamma: 0.95
    delta: 0.98
    episodes_per_iteration: 8
    max_horizon: 40
    run_seed: 3
controller:
  ros__parameters:
    mode: lockstep
    u_low: [-10.0]
    u_high: [10.0]
    safe_command: [0.0]
    rate_hz: 10.0
    state_timeout: 2.0
mcem_run:
  ros__parameters:
    driver: external
    iterations: 2
