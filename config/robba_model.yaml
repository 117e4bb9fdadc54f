# Robba physical model (mcem_ros.models.robba.RobbaParams.from_yaml). Flat keys, SI units.
# Facts from the paper (Vlassis et al., section 5): 2 kg total, 12 cm wheels, 21 cm tall,
# two 12 V 152 rpm geared motors, 64-pulse encoders, ADXL203 + ADXRS300. Everything else is an
# estimate for a robot of that build, used in the NXTway-GS two-wheeled pendulum equations.
robba:
  wheel_radius: 0.06        # 12 cm wheels (paper)
  wheel_mass: 0.1           # estimate: each wheel with hub
  wheel_inertia: null       # null = m R^2 / 2 (uniform disc)
  body_mass: 1.8            # 2 kg total (paper) minus two wheels
  body_com_height: 0.09     # estimate: centre of mass a little under half the 21 cm height
  body_inertia: null        # null = M L^2 / 3 (NXTway-GS convention)
  motor_inertia: 1.0e-3     # estimate: n^2 Jm, rotor ~1e-6 kg m^2 through a ~30:1 gearbox
  torque_constant: 0.75     # n Kt at the shaft: 12 V / 0.75 V s/rad = 16 rad/s = 152 rpm no-load
  back_emf_constant: 0.75   # n Kb at the shaft (same as n Kt in SI)
  motor_resistance: 9.0     # estimate: 1.3 A stall at 12 V, ~1 N m stall torque per motor
  motor_friction: 0.0       # fm, folded into the back-EMF damping
  wheel_friction: 0.0       # fw, rolling on a hard floor
  gravity: 9.81
  max_voltage: 12.0         # 12 V motor battery (paper); the command saturates at +-12 V
  dt: 0.02                  # 50 Hz control, a rate the ooPIC loop can hold
  substeps: 4               # RK4 substeps of 5 ms (fastest pole ~ -42 /s)
  fall_angle_deg: 45.0      # beyond 45 deg the 12 V motors cannot lift the body back (fallen)
  tilt_noise_deg: 1.0       # start: upright plus this std of tilt
  rate_noise_deg: 2.0       # start tilt-rate std (deg/s)
  # start kick: equal voltage on both motors. With these parameters the LQR of lqr_gain()
  # recovers from 12 V held up to ~0.08 s but not 0.1 s or longer (0.2 s: always falls);
  # 0.06 s leaves a margin and throws the body back by ~16 deg.
  kick_voltage: 12.0
  kick_duration: 0.06
  voltage_noise_std: 0.05   # process noise on the applied voltage (V), PWM/battery ripple
  max_steps: 0
