# A differential-drive base as it is, learned from this file alone (mcem_run.driver: topics):
# its odometry publishes /odom (nav_msgs/Odometry), its IMU /imu (sensor_msgs/Imu), and its
# diff_drive_controller takes /cmd_vel (geometry_msgs/Twist: linear.x = v, angular.z = w). The
# task: drive from the start (x = 0, y and yaw near 0) to the goal x = 2 m, y = 0 and stay there.
# A person or the base itself brings it back between episodes; nothing of yours needs mcem_msgs:
#   mcem check-driver config/diff_drive_base.yaml   # the robot's topics, field by field
#   mcem run config/diff_drive_base.yaml            # learn
# (test/robots/unicycle_base.py is such a base: a unicycle in plain rclpy.)
#
# Why a linear policy can learn it: near the line y = 0 a unicycle is y' = v sin(yaw) ~ v yaw,
# yaw' = w, x' ~ v. So the speed is a law of the distance to go, v = theta_0 x + theta_1
# (v = k (2 - x) is theta = [-k, 2k]), and the steering one of the lateral error and heading,
# w = theta_2 y + theta_3 yaw (stable while it drives forward with theta_2, theta_3 < 0). Both
# are linear in x with a constant: the two features entries below.
/**:
  ros__parameters:
    task: custom
    obs_dim: 3                     # the three elements of topics_driver.state: x, y, yaw
    features: ["0 const", "1 2"]   # v from [x, 1]; w from [y, yaw]
topics_driver:
  ros__parameters:
    rate_hz: 50.0                  # ticks: each one takes the newest message of every source
    max_steps: 100                 # an episode ends after this many steps ('time limit')
    # Two sources. They may arrive at different rates (odometry at 20-50 Hz, an IMU at 100 Hz
    # or more): each tick uses the newest message of each; a slower source's value is held
    # while it is younger than its max_age, and a tick with no message that it has not used
    # yet gives no new state (the controller never sees one observation twice). A source
    # older than its max_age is a stale state, named in the log: no state goes out, so after
    # controller.state_timeout the controller sends the safe command and aborts the episode
    # (not learned from). test/robots/unicycle_base.py --odom-every 2 has odometry at half
    # the IMU's rate.
    sources: [odom, imu]
    odom:
      topic: /odom
      type: nav_msgs/msg/Odometry
      max_age: 0.25                # a newest message older than this [s] is a stale state
      stamp: header                # age from header.stamp (or 'arrival': when it arrived here)
      qos: sensor_data             # best effort: matches a reliable or a best-effort publisher
    imu:
      topic: /imu
      type: sensor_msgs/msg/Imu
      max_age: 0.25
      stamp: header
      qos: sensor_data
    # x, element by element: SOURCE.FIELD as `ros2 topic echo` prints it; a quaternion gives
    # .roll / .pitch / .yaw [rad] too. The heading comes from the IMU (the odometry's
    # pose.pose.orientation.yaw would do as well)
    state: ["odom.pose.pose.position.x", "odom.pose.pose.position.y", "imu.orientation.yaw"]
    command:
      topic: /cmd_vel
      type: geometry_msgs/msg/Twist  # geometry_msgs/msg/TwistStamped for Jazzy's diff_drive_controller
      fields: [linear.x, angular.z]  # output j goes to fields[j]: u_0 = v [m/s], u_1 = w [rad/s]
    reward:
      # exp(-(x - goal)^T Q (x - goal) - u^T R u) per step: about 0.02 at the start, 1 at the goal
      kind: goal
      goal: [2.0, 0.0, 0.0]
      Q: [1.0, 1.0, 0.1]           # the heading matters little once it is there
      R: [0.01, 0.01]
      # or an expression of x and u (>= 0), e.g.
      # kind: expression
      # expression: "exp(-(x[0] - 2.0)**2 - x[1]**2)"
    end:
      condition: "abs(x[1]) > 1.0 or x[0] < -1.0 or x[0] > 4.0"   # too far off [m]
      reason: left the area
    reset:
      # Drive home: u = home_command + K (home - x), clipped to u_low / u_high, until x is
      # inside the box. No linear law (no smooth time-invariant feedback at all) brings a
      # unicycle's whole pose home: backing up with v = -2 x while steering w = 2 (y - yaw)
      # brings x home and keeps the heading near y, but a base that stops beside the start
      # (x ~ 0, |y| large) cannot correct y without manoeuvring. So the start is a dock with a
      # funnel (test/robots/unicycle_base.py --home-assist): once the base has backed in, the
      # guide rails centre y and yaw, and the box below is reached. Without a dock, use
      # kind: operator (a person puts the base back and presses Enter in `mcem run`, or
      # publishes true on `ready`), or a simulator's reset service (kind: service,
      # service: /reset_pose, type: std_srvs/srv/Trigger, settle: none).
      kind: home
      home: [0.0, 0.0, 0.0]
      home_gain: [2.0, 0.0, 0.0,     # v row: K (home - x) = -2 x   (back up to x = 0)
                  0.0, -2.0, 2.0]    # w row: 2 y - 2 yaw           (heading toward y while backing)
      box: [-0.1, 0.1, -0.1, 0.1, -0.15, 0.15]   # [lo, hi] of x, y, yaw that ends the drive home
      timeout: 15.0                # the drive home must be over within this long [s]
learner:
  ros__parameters:
    theta0: [0.0, 0.0, 0.0, 0.0]   # it starts standing still
    sigma: [0.5, 1.0, 1.0, 1.0]    # exploration std of each gain, in command per unit of feature
    exploration: mirrored
    gamma: 0.99
    delta: 0.9999
    max_horizon: 100               # = topics_driver.max_steps
    shared_horizon: true
    episodes_per_iteration: 8
    run_seed: 1
controller:
  ros__parameters:
    mode: realtime
    rate_hz: 50.0                  # the base's control rate
    u_low: [-1.0, -2.0]            # v [m/s], w [rad/s]: the base's speed limits
    u_high: [1.0, 2.0]
    safe_command: [0.0, 0.0]       # standing still
    state_timeout: 0.5
    state_qos: reliable
mcem_run:
  ros__parameters:
    driver: topics
    driver_timeout: 60.0           # how long `mcem run` waits for the robot's topics [s]
    iterations: 10
