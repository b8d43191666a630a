"""Can the arm do what a scenario asks? Inverse dynamics along the reference, against the torque limits.

Checked before any process starts (harness.run.runner.prepare), so that a scenario no controller could
meet is reported as the scenario's fault, not the controller's.

At every control instant the arm must produce tau = RNEA(q_ref, dq_ref, ddq_ref) to follow the reference
(with the payloads in force on the arm, plus damping x dq_ref for viscous and F sign(dq_ref) for dry joint
friction: at rest none, since friction then holds the arm rather than loading it). The plant (plant_sim.
physics, docs/faults.md) applies live (1 + G) clamp(u, limit) + d, with G the active actuator gains, live 0
on a dead joint, limit tau_max lowered by torque_limit faults, and d the active joint torques, the motors'
ripple at q_ref, plus J(q)^T F for end-effector forces. So the command the reference needs is
u = (tau - d) / (live (1 + G)), and it must stay within the limit; where the robot has a torque-rate limit,
u's change per control period must stay within it too (except across the instants a disturbance switches on
or off: a step in the load is a step, whatever the controller does). J is taken at the reference pose, so
the figures are the need of a perfect tracker. Backlash is not counted: crossing its gap at a torque reversal
costs time, not torque. Each fault's part of tau, d, G, live and limit is its effect's ``need``
(harness.model.faults), a payload its ``body``.

A disturbance with a condition onset (``onset_when``) starts, here, at the first control instant from its
onset_s at which the reference meets the condition: where a perfect tracker would set it off. If the
reference never does, at onset_s itself, since an arm off the reference may still meet it (the
conservative side: it is counted as acting).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from harness.contract.reference import JointReference
from harness.contract.scenario import EeNear, Scenario
from harness.model.dynamics import PinRobot, ee_position, inverse_dynamics, pin_robot
from harness.model.faults import Body, NeedTerms, fault_effects
from harness.model.robots import Robot

RTOL = 1e-6  # a need equal to the limit is feasible


@dataclass(frozen=True)
class Shortfall:
    """The first instant a joint needs more than it has, and for how long in all."""

    joint: str
    what: str  # "torque" or "torque rate"
    t_s: float
    need: float  # Nm (or Nm/s)
    limit: float
    why: str  # what sets the limit there ("tau_max 50 Nm x (1 - 0.6), actuator fault")
    seconds: float  # total time over the limit

    def describe(self) -> str:
        unit = "Nm" if self.what == "torque" else "Nm/s"
        return (f"joint {self.joint} needs {abs(self.need):.4g} {unit} of {self.what} at t = {self.t_s:.2f} s, "
                f"its limit there is {self.limit:.4g} {unit} ({self.why}); over it for {self.seconds:.2f} s in all")


@dataclass(frozen=True)
class Needs:
    """Along the reference, at each control instant."""

    torque: np.ndarray  # (T, nq) what the arm must receive from its motors: RNEA less the loads, Nm
    gain: np.ndarray  # (T, nq) the actuator gain 1 + G in force; 0 on a dead joint
    limit: np.ndarray  # (T, nq) the torque limit in force, Nm
    command: np.ndarray  # (T, nq) the command that gives that torque, torque / gain (inf where none can)
    switching: np.ndarray  # (T,) whether a disturbance switched on or off since the previous instant


def condition_onsets(scenario: Scenario, robot: Robot, ref: JointReference) -> list[float | None]:
    """When each disturbance with a condition onset starts along the reference (see above); None for the
    others."""
    pr = pin_robot(robot)
    out: list[float | None] = []
    ee: np.ndarray | None = None
    for d in scenario.disturbances:
        c = d.onset_when
        if c is None:
            out.append(None)
            continue
        if isinstance(c, EeNear):
            if ee is None:
                ee = np.array([ee_position(pr, q) for q in ref.q])
            holds = np.linalg.norm(ee - np.asarray(c.point, float), axis=1) <= c.within_m
        else:
            holds = np.abs(ref.dq[:, c.joint]) > c.above_rad_s
        holds &= ref.t >= d.onset_s - 1e-12
        out.append(float(ref.t[np.argmax(holds)]) if holds.any() else d.onset_s)
    return out


def needed_commands(scenario: Scenario, robot: Robot, ref: JointReference) -> Needs:
    pr = pin_robot(robot)
    n = len(ref.t)
    effects = fault_effects(scenario.disturbances, robot, scenario.physics_rate_hz)  # what each fault does
    tau = np.zeros((n, robot.nq))
    fired = condition_onsets(scenario, robot, ref)
    loads = [i for i, e in enumerate(effects) if e.body is not None]
    models: dict[tuple[int, ...], PinRobot] = {}
    for k in range(n):  # with the payloads on the arm at that instant
        on = tuple(i for i in loads if scenario.disturbances[i].active(ref.t[k], fired[i]))
        if on not in models:
            models[on] = _with_payloads(pr, [effects[i].body for i in on])
        tau[k] = inverse_dynamics(models[on], ref.q[k], ref.dq[k], ref.ddq[k])
    terms = NeedTerms(ref, pr, tau, ext=np.zeros_like(tau), gain=np.ones((n, robot.nq)),
                      live=np.ones((n, robot.nq)), limit=np.tile(np.asarray(robot.tau_max, float), (n, 1)))
    active_sets = np.zeros((n, len(scenario.disturbances)), dtype=bool)
    for i, (d, e) in enumerate(zip(scenario.disturbances, effects)):
        on = np.array([d.active(t, fired[i]) for t in ref.t])
        scale = np.array([d.strength(t, fired[i]) for t in ref.t])[:, None]  # the profile's factor
        active_sets[:, i] = on
        e.need(terms, on, scale)
    switching = np.r_[False, np.any(active_sets[1:] != active_sets[:-1], axis=1)]
    gain = terms.gain * terms.live
    need = terms.tau - terms.ext
    with np.errstate(divide="ignore", invalid="ignore"):
        u = need / gain
    stuck = gain <= 0  # no torque there: feasible only if none is needed
    u[stuck] = np.where(np.abs(need[stuck]) > 1e-9, np.inf, 0.0)
    return Needs(need, gain, terms.limit, u, switching)


def _with_payloads(pr: PinRobot, payloads: list[Body]) -> PinRobot:
    """The arm carrying ``payloads`` at the end-effector frame (a copy of pinocchio's model)."""
    if not payloads:
        return pr
    model = pin.Model(pr.model)
    frame = model.frames[pr.ee_frame_id]
    for p in payloads:
        body = pin.Inertia(p.mass, p.com, np.diag(p.inertia))
        model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + frame.placement.act(body)
    return PinRobot(model, model.createData(), pr.ee_frame_id, pr.robot)


def shortfalls(scenario: Scenario, robot: Robot, ref: JointReference) -> list[Shortfall]:
    """Every joint that needs more torque (or torque rate) than it has, first instant first."""
    needs = needed_commands(scenario, robot, ref)
    u, gain, limit, switching = needs.command, needs.gain, needs.limit, needs.switching
    dt = 1.0 / scenario.control_rate_hz
    out = []
    over = np.abs(u) > limit * (1 + RTOL)
    for j in np.flatnonzero(over.any(axis=0)):
        k = int(np.argmax(over[:, j]))
        g, lim = gain[k, j], limit[k, j]
        why = f"tau_max {lim:g} Nm" + ("" if lim == robot.tau_max[j] else ", lowered by a fault")
        why += "" if g == 1.0 else (f" x {g:.3g}, the actuator gain after faults" if g > 0 else ": a dead motor")
        need = float(abs(needs.torque[k, j]))
        out.append(Shortfall(robot.joint_names[j], "torque", float(ref.t[k]), need, float(lim * max(g, 0.0)), why,
                             float(over[:, j].sum() * dt)))
    if robot.tau_rate_max is not None and len(u) > 1:
        rate = np.abs(np.diff(u, axis=0)) / dt
        rate[switching[1:]] = 0.0
        fast = rate > robot.tau_rate_max * (1 + RTOL)
        for j in np.flatnonzero(fast.any(axis=0)):
            k = int(np.argmax(fast[:, j]))
            out.append(Shortfall(robot.joint_names[j], "torque rate", float(ref.t[k + 1]), float(rate[k, j]),
                                 float(robot.tau_rate_max), "the robot's torque-rate limit",
                                 float(fast[:, j].sum() * dt)))
    return sorted(out, key=lambda s: s.t_s)
