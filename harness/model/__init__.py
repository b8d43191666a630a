"""The arm as a model: robot descriptions (MJCF, read by MuJoCo and pinocchio), rigid-body dynamics with
one cached pinocchio model per robot, the IK that turns a path into a joint reference.

May import: harness.contract, numpy, MuJoCo (robot files), pinocchio (dynamics, IK).
"""
