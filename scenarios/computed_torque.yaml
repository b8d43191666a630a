# The computed-torque baseline on the default path: the reference controller the tests build on.
name: computed_torque
description: 3R arm, hypotrochoid, d0, 100 Hz, lockstep, computed-torque baseline (rigid-body model, no observer)
robot: serial_3r
plant: sim
clock: lockstep
duration_s: 10
control_rate_hz: 100
seed: 0
controller:
  kind: computed_torque
  kp: 400
  kd: 40
path:
  kind: hypotrochoid
  c: 0.05            # spans about 0.3 m: well inside the 0.99 m reach
  period_s: 10
  centre: [0.55, 0.0, 0.25]
  plane: xy
checks:
  ee_rmse_max_m: 0.005
  ee_max_err_max_m: 0.02
