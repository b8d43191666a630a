"""The arm in MuJoCo: zero-order hold of the torque in force, limits, disturbances.

Plain functions of the time and the command; no clock and no transport here, so
lockstep and realtime share every line of the physics. What each fault adds is its effect
(harness.model.faults: ``drive``, ``joint_terms``, ``body``, ``transmit``); the step puts the active ones' parts
together in the scenario's order. The condition onsets are watched here, on the true state (``trigger``); the
times they fired (``fired``) are read by the sensors as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from harness.contract.scenario import ONSET_TOLERANCE_S, Constant, DisturbanceSpec, EeNear
from harness.model.faults import JointTerms, StepInputs, fault_effects
from harness.model.robots import Robot, mujoco_model
from harness.model.robots.tree import combine_inertias, matrix_quat, quat_matrix

EDGE_S = 1e-9  # steady: a fault's start or end this close to the steps' span counts as inside it


@dataclass
class StepReport:
    clamped: bool  # the torque in force exceeded the limits on some joint
    onsets: list[str]  # disturbances that started during this step


class ArmPhysics:
    """MuJoCo model and data of one robot, stepped at a fixed physics rate."""

    def __init__(self, robot: Robot, physics_rate_hz: float, disturbances: list[DisturbanceSpec]) -> None:
        self.robot = robot
        self.disturbances = list(disturbances)
        # what each fault does (harness.model.faults), in the scenario's order: the order their parts add up in
        self.effects = fault_effects(self.disturbances, robot, physics_rate_hz)
        self.model = mujoco_model(robot, ee_force=any(e.EE_FORCE for e in self.effects))
        self.model.opt.timestep = 1.0 / physics_rate_hz
        self.data = mujoco.MjData(self.model)
        self.nq = robot.nq
        self.dt = self.model.opt.timestep
        self._started = [False] * len(self.disturbances)
        # condition onsets: the time each fired (None: not yet), read by the sensors too (plant_sim.sensors)
        self.fired: list[float | None] = [None] * len(self.disturbances)
        self._watched = tuple(i for i, d in enumerate(self.disturbances) if d.onset_when is not None)
        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, robot.ee_frame)
        if self._site < 0:
            raise ValueError(f"robot {robot.name}: no site {robot.ee_frame!r} in its MuJoCo model")
        # the EE conditions' kinematics on data of their own: ours is mid-step, and its Jacobians must stay
        # consistent with the positions mj_step computed
        self._points = {i: np.asarray(self.disturbances[i].onset_when.point, float) for i in self._watched
                        if isinstance(self.disturbances[i].onset_when, EeNear)}
        self._kin = mujoco.MjData(self.model) if self._points else None
        self._x3 = np.zeros(3)
        # faults that change the arm itself (joint friction, a payload): the model's own numbers, as loaded
        self._joint_terms = [i for i, e in enumerate(self.effects) if e.acts_in("joint_terms")]
        self._bodies = [i for i, e in enumerate(self.effects) if e.body is not None]
        self._changes = bool(self._joint_terms or self._bodies)
        self._changed: tuple[int, ...] = ()
        self._ee_body = int(self.model.site_bodyid[self._site])
        b = self._ee_body
        self._body0 = (float(self.model.body_mass[b]), self.model.body_ipos[b].copy(),
                       self.model.body_iquat[b].copy(), self.model.body_inertia[b].copy())
        self._damping0 = self.model.dof_damping[: self.nq].copy()
        self._frictionloss0 = self.model.dof_frictionloss[: self.nq].copy()
        self._terms = JointTerms(self.model.dof_damping[: self.nq], self.model.dof_frictionloss[: self.nq])
        for e in self.effects:
            e.configure(self.model, self.dt)
        # preallocated: the 1 kHz loop allocates nothing
        self._tau = np.zeros(self.nq)
        self._low = np.zeros(self.nq)  # -limit
        # the step's inputs stay at their neutral values (limits, unit gains, live joints, no load, no ripple)
        # until a fault acts; then they are reset at the start of every step after one in which one acted
        self._in = StepInputs.make(self.data.qpos[: self.nq])
        self._inputs_changed = True  # and before the first
        self._ctrl = self.data.ctrl[: self.nq]  # views of MuJoCo's buffers, which never move
        self._qfrc_applied = self.data.qfrc_applied[: self.nq]
        # the end-effector force (N, world frame): the ctrl of the EE force actuators (mujoco_model's ee_force)
        self._ee_ctrl = self.data.ctrl[self.nq:]
        self.applied = np.zeros(self.nq)  # torque the motors put on the joints (after clamp, faults, backlash)
        # the transmissions between motor and link (a backlash; at most one per scenario)
        self._transmits = [i for i, e in enumerate(self.effects) if e.acts_in("transmit")]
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
        self._terms.damping[:] = self._damping0
        self._terms.frictionloss[:] = self._frictionloss0
        for i in self._joint_terms:
            fired = self.fired[i]
            if self.disturbances[i].active(t, fired):
                self.effects[i].joint_terms(self._terms, t, fired)
        active = tuple(i for i in self._bodies if self.disturbances[i].active(t, self.fired[i]))
        if active == self._changed:
            return
        self._changed = active
        b = self._ee_body
        mass, com, iquat, moments = self._body0
        r = quat_matrix(iquat)
        inertia = r @ np.diag(moments) @ r.T
        site_r, site_p = quat_matrix(m.site_quat[self._site]), m.site_pos[self._site]
        for i in active:  # its frame: the end-effector site's, on the site's body
            body = self.effects[i].body
            mass, com, inertia = combine_inertias(mass, com, inertia, body.mass, site_p + site_r @ body.com,
                                                  site_r @ np.diag(body.inertia) @ site_r.T)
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
            if d.active(t0, fired) and (not self.effects[i].STEADY or not isinstance(d.profile, Constant)):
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
        x = self._in
        if self._inputs_changed:
            x.neutral(self.robot.tau_max)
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
            self.effects[i].drive(x, t, fired)
        if self.hold_damping is not None:
            # damped hold after a watchdog trip: gravity compensation plus joint damping
            self._tau[:] = self.data.qfrc_bias[: self.nq] - self.hold_damping * self.dq
            clamped = self.clamp(self._tau, self._tau, x.limit)
        else:
            clamped = self.clamp(command, self._tau, x.limit)
        np.multiply(self._tau, x.gain, out=self.applied)
        self.applied *= x.live
        self.applied += x.ripple
        for i in self._transmits:
            self.effects[i].transmit(self.applied, self.data.qacc, self.dt, t, self.fired[i])
        self._ctrl[:] = self.applied
        self._qfrc_applied[:] = x.ext
        if self._ee_ctrl.size:
            self._ee_ctrl[:] = x.force
        if dt is None:
            mujoco.mj_step(self.model, self.data, n)
        else:
            self.model.opt.timestep = dt
            try:
                mujoco.mj_step(self.model, self.data)
            finally:
                self.model.opt.timestep = self.dt
        return StepReport(clamped, onsets)
