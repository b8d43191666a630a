# The nightly suite: the paper's table in small (paths x disturbances x controllers on the 3R arm, lockstep,
# so the metrics repeat exactly) plus the default run under timing jitter. About 20-30 s with --jobs 2.
#   hil suite scenarios/nightly.yaml --jobs 2 --baseline scenarios/nightly.baseline.json --history runs/nights
# or on a Dask cluster (docs: README, "Suites"):
#   hil suite scenarios/nightly.yaml --cluster tcp://HOST:8786 --baseline scenarios/nightly.baseline.json
# After an intended change of behaviour, rewrite the baseline (and commit it with the change):
#   hil suite scenarios/nightly.yaml --jobs 2 --baseline scenarios/nightly.baseline.json --update-baseline
#
# Limits per controller, a little above what each achieved on 2026-12-15 (RMSE / max end-effector error):
#   momentum Koopman MPC: 0.45-2.1 mm / 2.8-23 mm over every path and disturbance
#   computed torque:      0.03-0.04 mm / 0.05-0.08 mm undisturbed; 45 mm (d1), 81 mm (d2), 190 mm (d3) disturbed
# Computed torque has no estimate of a disturbance, so under d1-d3 it leaves the path by centimetres: those
# variants expect failure against its own limits (the report shows XFAIL, never PASS), and a pass there would
# mean a disturbance stopped reaching the plant. How badly it fails is the baseline's to watch.
name: nightly
description: 3R arm, 2 paths x 4 disturbances x (computed torque, momentum Koopman MPC), plus jitter seeds
scenarios:
  - matrix:
      base: computed_torque.yaml
      paths: &paths
        hypo: {kind: hypotrochoid, c: 0.05, period_s: 10, centre: [0.55, 0.0, 0.25], plane: xy}
        petal: {kind: petal, c: 0.05, period_s: 10, centre: [0.55, 0.0, 0.25], plane: xy}
      disturbances:
        d0: &d0 []
        d1: &d1 [{kind: actuator_fault, gain: -0.6, onset_s: 2}]
        # 2 Nm, not the paper's 10: from 5 Nm up the computed-torque baseline drives joint 3 past its range
        # (hil check: joint_limits), which the nightly would report every night until the Koopman controller lands
        d2: &d2 [{kind: joint_torque, torque: [2, 2, 2], onset_s: 2}]
        d3: &d3 [{kind: ee_force, force: [20, 20, 20], onset_s: 2}]
      controllers:
        momentum: {kind: koopman_mpc, model: ../models/3r_momentum.npz, r_weight: 0.01, du_weight: 0.1}
      set:
        duration_s: 10
        checks: {ee_rmse_max_m: null, ee_max_err_max_m: null}
        criteria:
          - {name: tracking, metric: ee_error, reduce: rms, success: "<= 2.5 mm", acceptable: "<= 4 mm"}
          - {name: worst_error, metric: ee_error, reduce: max, success: "<= 28 mm", acceptable: "<= 40 mm"}
  - matrix:
      base: computed_torque.yaml
      paths: *paths
      disturbances: {d0: *d0}
      controllers: &ct {ct: {kind: computed_torque, kp: 400, kd: 40}}
      set: &ct_limits
        duration_s: 10
        checks: {ee_rmse_max_m: null, ee_max_err_max_m: null}
        criteria:
          - {name: tracking, metric: ee_error, reduce: rms, success: "<= 0.1 mm", acceptable: "<= 0.2 mm"}
          - {name: worst_error, metric: ee_error, reduce: max, success: "<= 0.2 mm", acceptable: "<= 0.5 mm"}
  - matrix:
      base: computed_torque.yaml
      paths: *paths
      disturbances: {d1: *d1, d2: *d2, d3: *d3}
      controllers: *ct
      set: {<<: *ct_limits, expect: failure}
  - file: computed_torque.yaml
    id: default-jitter
    seed: 1
    set:
      jitter:
        state_latency: {constant_ms: 2, random_ms: 3}
        command_latency: {constant_ms: 1}
        state_drop_probability: 0.02
      checks: {ee_rmse_max_m: null, ee_max_err_max_m: null, latency_p99_max_ms: 8, drops_max: 30}
      criteria:
        - {name: tracking, metric: ee_error, reduce: rms, success: "<= 0.2 mm", acceptable: "<= 0.5 mm"}
        - {name: worst_error, metric: ee_error, reduce: max, success: "<= 0.5 mm", acceptable: "<= 1 mm"}
