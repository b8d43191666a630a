# d2: a constant 10 Nm on every joint from t = 2 s.
name: ct_d2
description: 3R hypotrochoid under the paper's constant joint torque d2
robot: serial_3r
duration_s: 10
control_rate_hz: 100
controller: {kind: computed_torque, kp: 400, kd: 40}
path: {kind: hypotrochoid, c: 0.05, period_s: 10, centre: [0.55, 0.0, 0.25], plane: xy}
disturbances:
  - {kind: joint_torque, torque: [10, 10, 10], onset_s: 2}
checks:
  ee_rmse_max_m: 0.35  # the computed-torque baseline has no integral action: it rides 0.28 m off the path
