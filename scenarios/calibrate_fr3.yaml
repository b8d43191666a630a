# Excitation for calibrating the sim to an FR3 (hil calibrate): every joint swings both ways at its own
# frequency (no two alike, so the fit can tell the joints apart), from rest (a 2 s ramp), within a quarter of
# each joint's range either side of the home pose, tracked by computed torque with soft gains: torques,
# torque rates and joint ranges stay well inside the arm's limits and the bridge's guards. Run it on the arm
# (--plant fr3 --robot-ip IP), then `hil calibrate` its logs (README, "Calibrating the sim to your arm").
name: calibrate_fr3
description: FR3 calibration excitation, 200 Hz, realtime, joint sines from rest, computed torque
robot: fr3
plant: sim
clock: realtime
duration_s: 20
control_rate_hz: 200
physics_rate_hz: 1000
seed: 1
controller:
  kind: computed_torque
  kp: 100
  kd: 20
path:
  kind: joint_sine
  amp: [0.6, 0.45, 0.6, 0.4, 0.8, 0.6, 0.8]          # rad, about the home pose
  freq_hz: [0.15, 0.19, 0.23, 0.27, 0.31, 0.37, 0.41]  # peak speeds 0.57 .. 2.06 rad/s
  ramp_s: 2.0
watchdog_ms: 100
checks:
  allow_error_events: false
