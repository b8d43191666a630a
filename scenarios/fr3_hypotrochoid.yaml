# The FR3 hypotrochoid (the paper's FR3 experiment runs at 200 Hz). Realtime clock: a real arm has no
# lockstep. The same file runs on the MuJoCo plant (--plant sim) and on an FR3 or the franka-sim
# emulator (--plant fr3 --robot-ip IP); the bridge first brings the arm to the path's start pose.
name: fr3_hypotrochoid
description: FR3, hypotrochoid around the home pose's flange point, 200 Hz, realtime, computed-torque baseline
robot: fr3
plant: sim
clock: realtime
duration_s: 10
control_rate_hz: 200
physics_rate_hz: 1000
seed: 0
controller:
  kind: computed_torque
  kp: 400
  kd: 40
path:
  kind: hypotrochoid
  c: 0.03            # spans about 0.18 m in the horizontal plane
  period_s: 10
  plane: xy          # centre: the flange at the home pose
watchdog_ms: 100        # the controller may miss up to 19 of its 5 ms steps; the bridge still writes every 1 ms
checks:
  ee_rmse_max_m: 0.01
  ee_max_err_max_m: 0.03
