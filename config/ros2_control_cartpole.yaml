# A ros2_control robot as it is, learned from this file alone (mcem_run.driver: topics): an
# effort-controlled cart-pole whose joint_state_broadcaster publishes /joint_states, whose
# forward command controller takes /effort_controller/commands, and whose simulator resets on
# /reset_simulation (std_srvs/Empty, as gazebo offers it). Nothing of yours needs mcem_msgs:
#   mcem check-driver config/ros2_control_cartpole.yaml   # the robot's topics, field by field
#   mcem run config/ros2_control_cartpole.yaml            # learn
# (test/robots/joint_robot.py is such a robot: a MuJoCo cart-pole in plain rclpy.)
/**:
  ros__parameters:
    task: custom
    obs_dim: 4                     # the four elements of topics_driver.state
    features: ["0 1 2 3"]          # one output (the cart's effort), linear in all of x
topics_driver:
  ros__parameters:
    rate_hz: 50.0                  # ticks: each one takes the newest message of every source
    max_steps: 500                 # an episode ends after this many steps ('time limit')
    sources: [joints]              # each source: NAME.topic, NAME.type, NAME.max_age, NAME.stamp, NAME.qos
    joints:
      topic: /joint_states
      type: sensor_msgs/msg/JointState
      max_age: 0.25                # a newest message older than this [s] is a stale state
      stamp: header                # age from header.stamp (or 'arrival': when it arrived here)
      qos: sensor_data             # best effort: matches a reliable or a best-effort publisher
    # x, element by element: SOURCE.FIELD, JointState arrays indexed by joint name (the order
    # of name[] may change between messages)
    state: ["joints.position[slider]", "joints.position[hinge]",
            "joints.velocity[slider]", "joints.velocity[hinge]"]
    command:
      topic: /effort_controller/commands
      type: std_msgs/msg/Float64MultiArray     # one value per output, as forward command controllers take
    reward:
      kind: alive                  # 1 per step while the pole is up
      alive: 1.0
    end:
      condition: "abs(x[1]) > 0.2"   # the pole's angle [rad]
      reason: pole fell
    reset:
      kind: service                # call the simulator's reset, then wait for a new state
      service: /reset_simulation
      type: std_srvs/srv/Empty
      settle: none                 # none: the first state after the call; box / still: see docs/robot.md
      timeout: 10.0
learner:
  ros__parameters:
    theta0: [0.0, 0.0, 0.0, 0.0]
    sigma: [2.0]                   # exploration std of each gain, in command per unit of x
    exploration: mirrored
    gamma: 0.998
    delta: 0.99999
    max_horizon: 500               # = topics_driver.max_steps
    shared_horizon: true
    episodes_per_iteration: 10
    run_seed: 1
controller:
  ros__parameters:
    mode: realtime
    rate_hz: 50.0                  # the robot's control rate
    u_low: [-3.0]                  # the effort's limits
    u_high: [3.0]
    safe_command: [0.0]
    state_timeout: 0.5
    state_qos: reliable
mcem_run:
  ros__parameters:
    driver: topics
    driver_timeout: 60.0           # how long `mcem run` waits for the robot's topics and reset service [s]
    iterations: 10
