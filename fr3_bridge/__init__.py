"""The FR3 bridge: a real Franka Research 3 (or the franka-sim emulator) on the HIL wire.

``python -m fr3_bridge --robot-ip IP ...`` speaks exactly what ``plant_sim``
speaks (states at the control rate with seq = control step, applied-command
Status records, events, the final status detail), driving the arm through
pylibfranka in torque control at the robot's 1 kHz. It imports the harness
contract only, never the controller or plant_sim.
"""
