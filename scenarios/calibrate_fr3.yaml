# Excitation for calibrating the sim to an FR3 (hil calibrate): every joint swings both ways at its own
# frequency (no two alike, so the fit can tell the joints apart), from rest (a 2 s ramp), within a quarter of
# each joint's range either side of the home pose, tracked by joint impedance (libfranka's example gains:
# the torque for an error does not depend on the inertia the model believes, so joints whose drives the
# model does not know yet still move): on franka-sim through the bridge, torques within half the limits,
# 191 N m/s at most, joints 0.008 rad from the path; the bridge's torque-rate guard smooths the 200 Hz steps
# at 1 kHz (a few torque_rate_limited warnings), no other guard is reached. The plain sim's FR3 has no rotor
# inertia, and these gains at 200 Hz are too stiff for its bare wrist: run it on the arm
# (--plant fr3 --robot-ip IP), then `hil calibrate` its logs (README, "Calibrating the sim to your arm").
name: calibrate_fr3
description: FR3 calibration excitation, 200 Hz, realtime, joint sines from rest, joint impedance
robot: fr3
plant: sim
clock: realtime
duration_s: 20
control_rate_hz: 200
physics_rate_hz: 1000
seed: 1
controller:
  kind: joint_impedance
  stiffness: [600, 600, 600, 600, 250, 150, 50]   # N m/rad
  damping: [50, 50, 50, 50, 30, 25, 15]           # N m s/rad
path:
  kind: joint_sine
  amp: [0.6, 0.45, 0.6, 0.4, 0.5, 0.4, 0.4]          # rad, about the home pose
  freq_hz: [0.15, 0.19, 0.23, 0.27, 0.31, 0.37, 0.41]  # peak speeds 0.5 .. 1.0 rad/s
  ramp_s: 2.0
watchdog_ms: 100
checks:
  allow_error_events: false
