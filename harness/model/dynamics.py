"""Rigid-body quantities of a robot with pinocchio: plain functions over (model, data).

No state lives here besides pinocchio's own scratch `data` and one parsed
model per robot file (`pin_robot` builds the `pin.Model` once per process and
hands out a fresh `data` each call), so the controller, the IK, the metrics
and the bridge share one set of functions and one MJCF parse. Every function
returns a fresh array (pinocchio hands out views into `data` that the next
call overwrites). One `PinRobot` per thread: `data` is scratch space; the
model is only read after it is built.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from harness.model.robots import Robot

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass
class PinRobot:
    model: pin.Model
    data: pin.Data
    ee_frame_id: int
    robot: Robot


_MODELS: dict[tuple[str, str], pin.Model] = {}


def pin_robot(robot: Robot) -> PinRobot:
    """Pinocchio model of `robot` (from the same MJCF file MuJoCo loads) with data of its own."""
    key = (robot.name, str(robot.model_path))
    model = _MODELS.get(key)
    if model is None:
        model = _MODELS[key] = _build(robot)
    return PinRobot(model, model.createData(), model.getFrameId(robot.ee_frame), robot)


def _build(robot: Robot) -> pin.Model:
    model = pin.buildModelFromMJCF(str(robot.model_path))
    names = tuple(model.names)[1:]
    if names != robot.joint_names or model.nq != robot.nq or model.nv != robot.nq:
        raise ValueError(f"{robot.model_path}: pinocchio joints {names} differ from {robot.joint_names}")
    if not model.existFrame(robot.ee_frame):
        raise ValueError(f"{robot.model_path}: pinocchio has no frame {robot.ee_frame!r}")
    # MJCF has no element for these; copy them so pinocchio-side code can rely on the model
    model.lowerPositionLimit = np.array(robot.q_min)
    model.upperPositionLimit = np.array(robot.q_max)
    model.velocityLimit = np.array(robot.dq_max)
    model.effortLimit = np.array(robot.tau_max)
    return model


def mass_matrix(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """Full symmetric M(q) (pinocchio's CRBA fills the upper triangle only)."""
    m = pin.crba(pr.model, pr.data, q)
    return np.triu(m) + np.triu(m, 1).T


def inverse_mass_matrix(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """Full symmetric M(q)^-1 (pinocchio's computeMinverse fills the upper triangle only)."""
    m = pin.computeMinverse(pr.model, pr.data, q)
    return np.triu(m) + np.triu(m, 1).T


def inverse_mass_diagonal(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """The diagonal of M(q)^-1 (the upper triangle pinocchio fills holds it; no full matrix is formed)."""
    return np.diagonal(pin.computeMinverse(pr.model, pr.data, q)).copy()


def momentum(pr: PinRobot, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Generalised momentum p = M(q) dq, as RNEA(q, 0, dq) - g(q): no matrix is formed (5x faster than M @ dq)."""
    return pin.rnea(pr.model, pr.data, q, np.zeros(pr.model.nv), dq) - pin.computeGeneralizedGravity(pr.model, pr.data, q)


def gravity(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    return pin.computeGeneralizedGravity(pr.model, pr.data, q).copy()


def nonlinear_effects(pr: PinRobot, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """C(q, dq) dq + g(q)."""
    return pin.nonLinearEffects(pr.model, pr.data, q, dq).copy()


def inverse_dynamics(pr: PinRobot, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """The joint torques that give accelerations ddq at (q, dq): RNEA."""
    return pin.rnea(pr.model, pr.data, q, dq, ddq).copy()


def forward_dynamics(pr: PinRobot, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Joint accelerations from the articulated-body algorithm."""
    return pin.aba(pr.model, pr.data, q, dq, tau).copy()


def ee_position(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """End-effector position in the world frame, (3,)."""
    pin.forwardKinematics(pr.model, pr.data, q)
    return pin.updateFramePlacement(pr.model, pr.data, pr.ee_frame_id).translation.copy()


def ee_jacobian(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """Linear part of the end-effector Jacobian, world-aligned axes, (3, nq)."""
    return pin.computeFrameJacobian(pr.model, pr.data, q, pr.ee_frame_id, _LWA)[:3].copy()


def ee_position_jacobian(pr: PinRobot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both of the above from one forward-kinematics pass (the IK's inner loop)."""
    pin.computeJointJacobians(pr.model, pr.data, q)
    x = pin.updateFramePlacement(pr.model, pr.data, pr.ee_frame_id).translation.copy()
    return x, pin.getFrameJacobian(pr.model, pr.data, pr.ee_frame_id, _LWA)[:3].copy()


def ee_velocity_acceleration(
    pr: PinRobot, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """End-effector linear velocity and classical (not spatial) acceleration, world frame."""
    pin.forwardKinematics(pr.model, pr.data, q, dq, ddq)
    v = pin.getFrameVelocity(pr.model, pr.data, pr.ee_frame_id, _LWA).linear.copy()
    a = pin.getFrameClassicalAcceleration(pr.model, pr.data, pr.ee_frame_id, _LWA).linear.copy()
    return v, a
