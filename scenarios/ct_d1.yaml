# d1: actuator fault, the actuators deliver only 40 % of the command from t = 2 s (tau_d = -0.6 u).
name: ct_d1
description: 3R hypotrochoid under the paper's actuator fault d1
robot: serial_3r
duration_s: 10
control_rate_hz: 100
controller: {kind: computed_torque, kp: 400, kd: 40}
path: {kind: hypotrochoid, c: 0.05, period_s: 10, centre: [0.55, 0.0, 0.25], plane: xy}
disturbances:
  - {kind: actuator_fault, gain: -0.6, onset_s: 2}
checks:
  ee_rmse_max_m: 0.06  # baseline: about 0.045 m
