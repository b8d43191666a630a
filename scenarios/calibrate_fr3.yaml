# Excitation for calibrating the sim to an FR3 (hil calibrate): every joint through its speed range, both
# ways, safe on a real arm: targets in the middle half of each joint's range, torques within half the
# limits, the bridge's torque-rate and joint-limit guards never reached (a run that reaches one shows it as
# an event). Run it on the arm (--plant fr3 --robot-ip IP), then `hil calibrate` its logs.
name: calibrate_fr3
description: FR3 calibration excitation, 200 Hz, realtime, seeded smooth random motion around random targets
robot: fr3
plant: sim
clock: realtime
duration_s: 30
control_rate_hz: 200
physics_rate_hz: 1000
seed: 1
controller:
  kind: excitation
  kp: 15
  kd: 6
  noise: 6               # rad/s^2: the random acceleration's std, for speed in both directions
  noise_corr_s: 0.2
  hold_min_s: 0.6
  hold_max_s: 1.5
  target_margin: 0.25    # targets in the middle half of each joint's range
  torque_fraction: 0.5   # never more than half of any joint's torque limit
path:                    # only the start pose: the excitation does not track a path
  kind: hypotrochoid
  c: 0.001
  period_s: 30
  plane: xy
watchdog_ms: 100
checks:
  allow_error_events: false
