# Calibration run for the 3R arm (hil calibrate): seeded excitation that moves every joint both ways through
# its speed range, targets inside the middle 40 % of each joint range (target_margin 0.3) and well within the torque
# limits. Run it on the arm (a stand-in: a copy with robot: a robot file with a dynamics: block), then
#   hil calibrate runs/calibrate_3r-*/run.mcap --robot serial_3r --out serial_3r_lab.yaml
name: calibrate_3r
description: excitation for hil calibrate on the 3R arm (armature, damping, friction, payload, delay)
robot: serial_3r
plant: sim
clock: lockstep
duration_s: 4
control_rate_hz: 100
seed: 0
controller:
  kind: excitation
  target_margin: 0.3
  hold_min_s: 0.4
  hold_max_s: 1.0
  noise: 8
  torque_fraction: 0.5
path: {kind: hold}
checks: {allow_error_events: false}
