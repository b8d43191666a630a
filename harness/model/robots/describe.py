"""What the harness read of an arm, as text for people (``hil info --robot``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.model.dynamics import ee_position, gravity, mass_matrix, pin_robot
from harness.model.ik import arm_reach
from harness.model.robots import Robot
from harness.model.robots.agree import SAMPLES
from harness.model.robots.formats import format_of


def describe_robot(robot: Robot) -> str:
    pr = pin_robot(robot)
    home = np.asarray(robot.q_home)
    g = gravity(pr, home)
    m = mass_matrix(pr, home)
    lines = [f"robot {robot.name}: {robot.nq} joints, end effector {robot.ee_frame!r}"]
    if robot.source is not None:
        lines.append(f"  read from  {robot.source}")
    lines.append(f"  model file {robot.model_path}  (MuJoCo and pinocchio both load it)")
    if robot.source is not None:
        fmt = format_of(Path(robot.source))
        readers = "the source, MuJoCo and pinocchio" if fmt.foreign is not None else "MuJoCo and pinocchio"
        alone = "" if fmt.foreign is not None else f" (no parser but ours reads {fmt.name})"
        lines.append(f"  checked    {readers} agree on M(q), g(q) and forward dynamics at {SAMPLES} sample "
                     f"states{alone}")
    lines.append(f"  {'joint':<24} {'q_min':>8} {'q_max':>8} {'dq_max':>8} {'tau_max':>8} {'q_home':>8} {'g(home)':>8}")
    for j, name in enumerate(robot.joint_names):
        lines.append(f"  {name:<24} {robot.q_min[j]:8.4g} {robot.q_max[j]:8.4g} {robot.dq_max[j]:8.4g} "
                     f"{robot.tau_max[j]:8.4g} {home[j]:8.4g} {g[j]:8.3g}")
    rate = "none" if robot.tau_rate_max is None else f"{robot.tau_rate_max:g} Nm/s"
    lines.append(f"  torque-rate limit: {rate}")
    ee = ee_position(pr, home)
    lines.append(f"  end effector at home: [{ee[0]:.4f}, {ee[1]:.4f}, {ee[2]:.4f}] m; reach {arm_reach(pr)[1]:.3g} m "
                 "(what a scenario's c: 4% is a share of)")
    ev = np.linalg.eigvalsh(m)
    lines.append(f"  M(q_home): eigenvalues {ev[0]:.3g} .. {ev[-1]:.3g} kg m^2 (condition {ev[-1] / ev[0]:.3g})")
    lines.append(f"  gravity at home uses {np.max(np.abs(g) / robot.tau_max):.0%} of the torque limit at most")
    lines.extend(_dynamics_lines(robot))
    lines.extend(f"  note: {n}" for n in robot.notes)
    return "\n".join(lines)


def _dynamics_lines(robot: Robot) -> list[str]:
    """The robot file's dynamics block as applied (what the plant steps beyond the description)."""
    d = robot.dynamics
    if d is None:
        return []
    out = ["  dynamics (the robot file's; MuJoCo steps all of it, pinocchio's M(q) has the armature):"]
    for name, unit in (("armature", "kg m^2"), ("damping", "N m s/rad"), ("frictionloss", "N m")):
        v = getattr(d, name)
        if v is not None:
            out.append(f"    {name:<13} {' '.join(f'{x:.4g}' for x in v)} {unit}")
    if d.payload is not None:
        out.append(f"    payload       {d.payload.mass:g} kg at {d.payload.com} m (end-effector frame)")
    out.append(f"    delay         {d.delay_ms:g} ms, command to torque (the sim plant adds it)")
    if d.fitted_from:
        out.append(f"    fitted from   {len(d.fitted_from)} log(s): {', '.join(d.fitted_from[:3])}"
                   f"{' ...' if len(d.fitted_from) > 3 else ''}")
    return out
