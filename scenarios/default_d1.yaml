# The default run: the paper's 3R arm tracing a hypotrochoid in lockstep with the paper's controller
# (momentum Koopman model + linear GESO + PIQP MPC), using the committed model models/3r_momentum.npz.
name: default_d1
description: 3R arm, hypotrochoid, actuator fault d1 (tau_d = -0.6 u) from 2 s, 100 Hz, lockstep, momentum Koopman MPC with GESO
robot: serial_3r
plant: sim
clock: lockstep
duration_s: 10
control_rate_hz: 100
seed: 0
controller:
  kind: koopman_mpc
  model: ../models/3r_momentum.npz
  observer: true
  k1: 40
  k2: 800
  horizon: 20
  q_weight: 1.0e+4
  p_weight: 1.0
  r_weight: 0.01
  du_weight: 0.1     # input-rate penalty: without it a step disturbance can start Nyquist-rate chatter
path:
  kind: hypotrochoid
  c: 0.05            # spans about 0.3 m: well inside the 0.99 m reach
  period_s: 10
  centre: [0.55, 0.0, 0.25]
  plane: xy
disturbances:
  - {kind: actuator_fault, gain: -0.6, onset_s: 2}
checks:
  ee_rmse_max_m: 0.005   # the paper's proposed controller: 2.8 (d0) .. 4.5 (d2) mm
  ee_max_err_max_m: 0.02
