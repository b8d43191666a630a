# d3: a constant [20, 20, 20] N at the end effector, world frame, from t = 2 s.
name: ct_d3
description: 3R hypotrochoid under the paper's end-effector force d3
robot: serial_3r
duration_s: 10
control_rate_hz: 100
controller: {kind: computed_torque, kp: 400, kd: 40}
path: {kind: hypotrochoid, c: 0.05, period_s: 10, centre: [0.55, 0.0, 0.25], plane: xy}
disturbances:
  - {kind: ee_force, force: [20, 20, 20], onset_s: 2}
checks:
  ee_rmse_max_m: 0.25  # baseline: about 0.19 m; the Koopman-GESO controller is meant to fix this
