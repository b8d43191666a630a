"""The arm in MuJoCo: zero-order hold of the torque in force, limits, disturbances.

Plain functions of the time and the command; no clock and no transport here, so
lockstep and realtime share every line of the physics. The condition onsets are watched here, on the
true state (``trigger``); the times they fired (``fired``) are read by the sensors as well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from harness.contract.scenario import (
    ONSET_TOLERANCE_S,
    ActuatorFault,
    Backlash,
    Constant,
    CoulombFriction,
    DeadJoint,
    DisturbanceSpec,
    EeNear,
    EndEffectorForce,
    JointDamping,
    JointTorque,
    Payload,
    TorqueLimit,
    TorqueRipple,
)
from harness.model.robots import Robot, mujoco_model
from harness.model.robots.tree import combine_inertias, matrix_quat, quat_matrix

# faults whose push on the arm does not depend on its state, or whose dependence MuJoCo computes itself (an
# end-effector force: its actuators' Jacobian): with a constant strength, steps under them get the same inputs
# from the same command (ArmPhysics.steady). Ripple (q) and backlash (the rotors' own motion) change with
# every step.
STATE_FREE = (ActuatorFault, TorqueLimit, DeadJoint, JointTorque, Payload, JointDamping, CoulombFriction,
              EndEffectorForce)
EDGE_S = 1e-9  # steady: a fault's start or end this close to the steps' span counts as inside it


@dataclass
class StepReport:
    clamped: bool  # the torque in force exceeded the limits on some joint
    onsets: list[str]  # disturbances that started during this step


class ArmPhysics:
    """MuJoCo model and data of one robot, stepped at a fixed physics rate."""

    def __init__(self, robot: Robot, physics_rate_hz: float, disturbances: list[DisturbanceSpec]) -> None:
        self.robot = robot
        self.model = mujoco_model(robot, ee_force=any(isinstance(d, EndEffectorForce) for d in disturbances))
        self.model.opt.timestep = 1.0 / physics_rate_hz
        self.data = mujoco.MjData(self.model)
        self.nq = robot.nq
        self.dt = self.model.opt.timestep
        self.disturbances = list(disturbances)
        self._started = [False] * len(self.disturbances)
        # condition onsets: the time each fired (None: not yet), read by the sensors too (plant_sim.sensors)
        self.fired: list[float | None] = [None] * len(self.disturbances)
        self._watched = tuple(i for i, d in enumerate(self.disturbances) if d.onset_when is not None)
        # the vector each disturbance needs, made once
        self._vectors = [_vector(d, robot) for d in self.disturbances]
        self._limit = np.zeros(robot.nq)
        self._gain = np.ones(robot.nq)
        self._live = np.ones(robot.nq)
        self._tmp = np.zeros(robot.nq)
        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, robot.ee_frame)
        if self._site < 0:
            raise ValueError(f"robot {robot.name}: no site {robot.ee_frame!r} in its MuJoCo model")
        # the EE conditions' kinematics on data of their own: ours is mid-step, and its Jacobians must stay
        # consistent with the positions mj_step computed
        self._points = {i: np.asarray(self.disturbances[i].onset_when.point, float) for i in self._watched
                        if isinstance(self.disturbances[i].onset_when, EeNear)}
        self._kin = mujoco.MjData(self.model) if self._points else None
        self._x3 = np.zeros(3)
        # faults that change the arm itself (a payload, joint friction): the model's own numbers, as loaded
        self._changes = [i for i, d in enumerate(self.disturbances)
                         if isinstance(d, (Payload, JointDamping, CoulombFriction))]
        self._changed: tuple[int, ...] = ()
        self._ee_body = int(self.model.site_bodyid[self._site])
        b = self._ee_body
        self._body0 = (float(self.model.body_mass[b]), self.model.body_ipos[b].copy(),
                       self.model.body_iquat[b].copy(), self.model.body_inertia[b].copy())
        self._damping0 = self.model.dof_damping[: self.nq].copy()
        self._frictionloss0 = self.model.dof_frictionloss[: self.nq].copy()
        if any(isinstance(d, CoulombFriction) for d in self.disturbances):
            # frictionloss is a soft constraint: at rest it lets a joint creep under a load below the friction.
            # MuJoCo's stiffest stable setting (time constant 2 dt) and a 0.99 impedance make the creep ~1e-3
            # rad/s, a stick; while sliding the force is exactly the friction whatever these are
            self.model.dof_solref[: self.nq, 0] = 2 * self.dt
            self.model.dof_solimp[: self.nq, :2] = 0.99
        # preallocated: the 1 kHz loop allocates nothing
        self._tau = np.zeros(self.nq)
        self._low = np.zeros(self.nq)  # -limit
        # the step's inputs stay at their neutral values (limits, unit gains, live joints, no load, no ripple)
        # until a fault acts; then they are reset at the start of every step after one in which one acted
        self._inputs_changed = True  # and before the first
        self._ctrl = self.data.ctrl[: self.nq]  # views of MuJoCo's buffers, which never move
        self._qfrc_applied = self.data.qfrc_applied[: self.nq]
        self._ext = np.zeros(self.nq)
        # the end-effector force (N, world frame): the ctrl of the EE force actuators (mujoco_model's ee_force)
        self._ee_ctrl = self.data.ctrl[self.nq:]
        self._force = np.zeros(3)
        self._f3 = np.zeros(3)
        self._ripple = np.zeros(self.nq)
        self.applied = np.zeros(self.nq)  # torque the motors put on the joints (after clamp, faults, backlash)
        # backlash (at most one): per joint the gap's position (motor less link, at the joint), the motor's
        # speed relative to the link, and the side its teeth touch (+1, -1; 0: in the gap)
        self._backlash = next((i for i, d in enumerate(self.disturbances) if isinstance(d, Backlash)), None)
        self._gap, self._slip, self._side = np.zeros(self.nq), np.zeros(self.nq), np.zeros(self.nq)
        self._playing = False
        self.hold_damping: np.ndarray | None = None

    # -- state accessors in the domain's words
    @property
    def time(self) -> float:
        return self.data.time

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[: self.nq]

    @property
    def dq(self) -> np.ndarray:
        return self.data.qvel[: self.nq]

    def reset(self, q: np.ndarray, dq: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[: self.nq] = q
        self.data.qvel[: self.nq] = dq
        mujoco.mj_forward(self.model, self.data)

    def gravity(self) -> np.ndarray:
        """Gravity torque at the current pose (MuJoCo's bias force at zero velocity)."""
        d = mujoco.MjData(self.model)
        d.qpos[:] = self.data.qpos
        mujoco.mj_forward(self.model, d)
        return d.qfrc_bias[: self.nq].copy()

    def clamp(self, command: np.ndarray, out: np.ndarray, limit: np.ndarray | None = None) -> bool:
        """``out`` = ``command`` clipped to +-``limit``; True when that changed it. Ufuncs, not np.clip: the
        same numbers, in a fifth of the time on an arm's few joints."""
        limit = self.robot.tau_max if limit is None else limit
        np.minimum(command, limit, out=out)
        np.negative(limit, out=self._low)
        np.maximum(out, self._low, out=out)
        return bool((out != command).any())

    def apply_arm_faults(self, t: float) -> None:
        """Put the active payloads, joint damping and dry friction on the model, from its loaded numbers.

        Damping and friction follow their profiles every step (a friction below zero is none: it cannot
        push); the payloads change the model's constants (mj_setConst), so only when the set of them in
        force changes."""
        m = self.model
        m.dof_damping[: self.nq] = self._damping0
        m.dof_frictionloss[: self.nq] = self._frictionloss0
        for i in self._changes:
            d = self.disturbances[i]
            fired = self.fired[i]
            if isinstance(d, JointDamping) and d.active(t, fired):
                np.multiply(self._vectors[i], d.strength(t, fired), out=self._tmp)
                m.dof_damping[: self.nq] += self._tmp
            elif isinstance(d, CoulombFriction) and d.active(t, fired):
                np.multiply(self._vectors[i], max(d.strength(t, fired), 0.0), out=self._tmp)
                m.dof_frictionloss[: self.nq] += self._tmp
        active = tuple(i for i in self._changes if isinstance(self.disturbances[i], Payload)
                       and self.disturbances[i].active(t, self.fired[i]))
        if active == self._changed:
            return
        self._changed = active
        b = self._ee_body
        mass, com, iquat, moments = self._body0
        r = quat_matrix(iquat)
        inertia = r @ np.diag(moments) @ r.T
        site_r, site_p = quat_matrix(m.site_quat[self._site]), m.site_pos[self._site]
        for i in active:  # its frame: the end-effector site's, on the site's body
            d = self.disturbances[i]
            mass, com, inertia = combine_inertias(mass, com, inertia, d.mass, site_p + site_r @ np.asarray(d.com),
                                                  site_r @ np.diag(d.inertia) @ site_r.T)
        moments, axes = np.linalg.eigh((inertia + inertia.T) / 2)
        if np.linalg.det(axes) < 0:
            axes[:, 0] = -axes[:, 0]
        m.body_mass[b], m.body_ipos[b] = mass, com
        m.body_inertia[b], m.body_iquat[b] = np.maximum(moments, 0.0), matrix_quat(axes)
        mujoco.mj_setConst(m, mujoco.MjData(m))  # scratch data: mj_setConst works at qpos0 and would reset ours

    def trigger(self) -> None:
        """Fire the condition onsets that hold on the true state now, each once, watched from its onset_s."""
        if not self._watched:
            return
        t = self.data.time
        kin = False
        for i in self._watched:
            d = self.disturbances[i]
            if self.fired[i] is not None or t < d.onset_s - ONSET_TOLERANCE_S:
                continue
            c = d.onset_when
            if isinstance(c, EeNear):
                if not kin:
                    self._kin.qpos[:] = self.data.qpos
                    mujoco.mj_kinematics(self.model, self._kin)
                    kin = True
                np.subtract(self._kin.site_xpos[self._site], self._points[i], out=self._x3)
                holds = float(np.dot(self._x3, self._x3)) <= c.within_m ** 2
            else:
                holds = abs(self.data.qvel[c.joint]) > c.above_rad_s
            if holds:
                self.fired[i] = t

    def steady(self, n: int) -> bool:
        """Whether the next ``n`` steps would all give MuJoCo the same inputs for one command: no fault of the
        arm's state acting, no condition watched, no fault starting, ending or changing strength within them,
        no damped hold (it acts on dq). Then ``step(command, n=n)`` makes them in one MuJoCo call, the same
        arithmetic bit for bit (each step's inputs would be computed from the same numbers)."""
        if self.hold_damping is not None:
            return False
        t0 = self.data.time
        lo, hi = t0 - EDGE_S, t0 + (n - 1) * self.dt + EDGE_S
        for i, d in enumerate(self.disturbances):
            fired = self.fired[i]
            if d.onset_when is not None and fired is None:
                if hi >= d.onset_s:
                    return False  # watched on every step's state
                continue
            start, end = d.window(fired)
            if lo <= start - ONSET_TOLERANCE_S <= hi or (end is not None and lo <= end <= hi):
                return False
            if d.active(t0, fired) and (not isinstance(d, STATE_FREE) or not isinstance(d.profile, Constant)):
                return False
        return True

    def step(self, command: np.ndarray, dt: float | None = None, n: int = 1) -> StepReport:
        """Advance one physics step holding ``command`` (full joint torque, gravity included); ``dt``: a
        shorter step than the model's (the realtime plant splits a step where a command takes effect); ``n``:
        that many steps of the model's length in one MuJoCo call, only where ``steady(n)`` holds.

        The arm gets (1 + G) clamp(u, limit) on its live joints plus the motors' ripple r(q), through the
        backlash (nothing while a motor crosses its gap), and the loads:
        G the active actuator gains, limit the robot's torque limits lowered by active torque_limit faults
        (docs/faults.md)."""
        t = self.data.time
        onsets: list[str] = []
        self.trigger()
        if self._changes:
            self.apply_arm_faults(t)
        if self._inputs_changed:
            self._limit[:] = self.robot.tau_max
            self._gain[:] = 1.0
            self._live[:] = 1.0
            self._ext[:] = 0.0
            self._force[:] = 0.0
            self._ripple[:] = 0.0
            self._inputs_changed = False
        for i, d in enumerate(self.disturbances):
            fired = self.fired[i]
            active = d.active(t, fired)
            if active and not self._started[i]:
                self._started[i] = True
                onsets.append(d.kind)
            if not active:
                continue
            self._inputs_changed = True
            if isinstance(d, ActuatorFault):
                np.multiply(self._vectors[i], d.strength(t, fired), out=self._tmp)
                self._gain += self._tmp
            elif isinstance(d, TorqueLimit):
                np.minimum(self._limit, self._vectors[i], out=self._limit)
            elif isinstance(d, DeadJoint):
                self._live[self._vectors[i]] = 0.0
            elif isinstance(d, TorqueRipple):
                amplitude, cycles, phase = self._vectors[i]
                np.multiply(cycles, self.q, out=self._tmp)
                self._tmp += phase
                np.sin(self._tmp, out=self._tmp)
                self._tmp *= amplitude
                self._tmp *= d.strength(t, fired)
                self._ripple += self._tmp
            elif isinstance(d, JointTorque):
                np.multiply(self._vectors[i], d.strength(t, fired), out=self._tmp)
                self._ext += self._tmp
            elif isinstance(d, EndEffectorForce):
                # at the end-effector point, in the world frame: MuJoCo applies J(q)^T F at every step's own q
                np.multiply(self._vectors[i], d.strength(t, fired), out=self._f3)
                self._force += self._f3
        if self.hold_damping is not None:
            # damped hold after a watchdog trip: gravity compensation plus joint damping
            self._tau[:] = self.data.qfrc_bias[: self.nq] - self.hold_damping * self.dq
            clamped = self.clamp(self._tau, self._tau, self._limit)
        else:
            clamped = self.clamp(command, self._tau, self._limit)
        np.multiply(self._tau, self._gain, out=self.applied)
        self.applied *= self._live
        self.applied += self._ripple
        if self._backlash is not None:
            self._transmit(t)
        self._ctrl[:] = self.applied
        self._qfrc_applied[:] = self._ext
        if self._ee_ctrl.size:
            self._ee_ctrl[:] = self._force
        if dt is None:
            mujoco.mj_step(self.model, self.data, n)
        else:
            self.model.opt.timestep = dt
            try:
                mujoco.mj_step(self.model, self.data)
            finally:
                self.model.opt.timestep = self.dt
        return StepReport(clamped, onsets)


    def _transmit(self, t: float) -> None:
        """The motors' torque through the backlash: zero while a motor crosses its gap (docs/faults.md)."""
        i = self._backlash
        d = self.disturbances[i]
        if not d.active(t, self.fired[i]):
            self._playing = False
            return
        width, inertia = self._vectors[i]
        if not self._playing:  # at the onset the teeth touch on the side the motor pushes
            self._playing = True
            for j in range(self.nq):
                self._side[j] = math.copysign(1.0, self.applied[j]) if self.applied[j] != 0.0 else 0.0
                self._gap[j] = self._side[j] * width[j] / 2
                self._slip[j] = 0.0
        for j in range(self.nq):
            u, half, side = float(self.applied[j]), width[j] / 2, self._side[j]
            if half == 0.0 or side * u > 0.0:
                continue  # no play, or pushed into the teeth it touches: the torque passes
            # in the gap the motor's torque turns its rotor alone, against the link's motion (its acceleration
            # of the last step: semi-implicit)
            h = self.model.opt.timestep  # this step's: a split step is shorter
            s = self._slip[j] + (u / inertia[j] - self.data.qacc[j]) * h
            g = self._gap[j] + s * h
            side = 0.0
            if abs(g) >= half:  # the teeth meet: an inelastic contact, the motor at the link's speed
                g, s, side = math.copysign(half, g), 0.0, math.copysign(1.0, g)
            self._gap[j], self._slip[j], self._side[j] = g, s, side
            self.applied[j] = 0.0


def _vector(d: DisturbanceSpec, robot: Robot) -> np.ndarray | tuple[np.ndarray, ...] | None:
    """The array a disturbance needs in the loop, made once (the loop allocates nothing)."""
    nq = robot.nq
    if isinstance(d, ActuatorFault):
        return np.broadcast_to(np.asarray(d.gain, float), (nq,)).copy()
    if isinstance(d, TorqueLimit):
        return np.broadcast_to(np.asarray(d.tau_max, float), (nq,)).copy()
    if isinstance(d, DeadJoint):
        return np.asarray(d.joints, dtype=int)
    if isinstance(d, JointTorque):
        return d.torques(np.asarray(robot.tau_max, float))
    if isinstance(d, CoulombFriction):
        return np.broadcast_to(np.asarray(d.torque, float), (nq,)).copy()
    if isinstance(d, Backlash):
        return tuple(np.broadcast_to(np.asarray(v, float), (nq,)).copy() for v in (d.width_rad, d.motor_inertia))
    if isinstance(d, TorqueRipple):  # a tuple, not rows of an array: unpacking rows would make views each step
        return tuple(np.broadcast_to(np.asarray(v, float), (nq,)).copy()
                     for v in (d.amplitude, d.cycles_per_rev, d.phase_rad))
    if isinstance(d, EndEffectorForce):
        return np.asarray(d.force, float)
    if isinstance(d, JointDamping):
        return np.broadcast_to(np.asarray(d.damping, float), (nq,)).copy()
    return None
