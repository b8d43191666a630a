# The FR3 hypotrochoid with the paper's controller in realtime: the same file runs on the MuJoCo plant
# (--plant sim) and on an FR3 or franka-sim (--plant fr3 --robot-ip IP). The controller plans for the
# state->torque latency it measures (delay_ms: auto, the default): without that the wrist (joint 7)
# drifts to its limit.
name: fr3_hypotrochoid_koopman
description: FR3, hypotrochoid, 200 Hz, realtime, momentum Koopman MPC with GESO,
  measured-latency compensation
robot: fr3
plant: sim
clock: realtime
duration_s: 10
control_rate_hz: 200
physics_rate_hz: 1000
seed: 0
controller:
  kind: koopman_mpc
  model: ../models/fr3_momentum.npz
  k1: 100.0
  k2: 2000.0
  horizon: 20
  q_weight: 10000.0
  p_weight: 1.0
  r_weight: 0.01
  du_weight: 10.0
  observer: true
  blocks:
  - 1
  - 1
  - 2
  - 4
  - 4
  - 8
  eps: 0.0001
path:
  kind: hypotrochoid
  c: 0.03
  period_s: 10
  plane: xy
watchdog_ms: 100
checks:
  ee_rmse_max_m: 0.01
  ee_max_err_max_m: 0.03
