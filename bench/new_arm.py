"""A new arm through the learning pipeline with nothing but defaults: collect, train, track.

    .venv/bin/python bench/new_arm.py [--arms panda ur5 ...] [--trajectories 60] [--out bench/out/new_arm]

Each arm is a URDF of the public example-robot-data package, every fixed-base manipulator it has: the panda
(its two fingers locked), the UR3, UR5 (its gripper welded on) and UR10, the Kinova Jaco 2, the Unitree Z1 and
the SO-101 (their grippers locked), used exactly as the README's "Using your own arm" says: the same commands a
user types, no option besides the arm and the folders; the path and the disturbance are sized by the arm's
own reach and torque limits in the scenario file ("3%", "20%"), not per arm.

    hil collect --robot ARM.urdf --trajectories K --jobs 2 --out DATA
    hil train --data DATA --model momentum --out MODEL        (prints the fitness report, chooses the gain)
    hil run SCENARIO    controller {kind: koopman_mpc, model: MODEL}, a 10 s hypotrochoid (c: 3% of the reach)
                        around the home pose, without disturbance (d0) and with 20% of the arm's smallest
                        torque limit on every joint from 2 s (d2)

Prints one table (collect and train wall time, the fitness verdict and the gain it chose, EE RMSE d0/d2
against the bar: 10 mm, and 2 % of the reach for an arm under 0.5 m) and writes it to bench/new_arm.md with
each run's plot under OUT.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
HIL = [sys.executable, "-m", "harness.cli.main"]
ERD = Path(str(importlib.metadata.distribution("example-robot-data").locate_file(
    "cmeel.prefix/share/example-robot-data/robots")))
ARMS = {
    "panda": ERD / "panda_description/urdf/panda.urdf",
    "ur3": ERD / "ur_description/urdf/ur3_robot.urdf",
    "ur5": ERD / "ur_description/urdf/ur5_gripper.urdf",
    "ur10": ERD / "ur_description/urdf/ur10_robot.urdf",
    "kinova": ERD / "kinova_description/robots/kinova.urdf",
    "z1": ERD / "z1_description/urdf/z1.urdf",
    "so101": ERD / "so_arm_description/urdf/so101.urdf",
}
PATH_C = "3%"  # of the arm's reach
TORQUE = "20%"  # of the arm's smallest joint torque limit, on every joint


def hil(*args: str, cwd: Path) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.monotonic()
    p = subprocess.run([*HIL, *args], cwd=cwd, capture_output=True, text=True)
    return time.monotonic() - t0, p


def scenario(folder: Path, arm: str, urdf: str, model: str, disturbed: bool) -> Path:
    data = {
        "name": f"{arm}_{'d2' if disturbed else 'd0'}", "robot": urdf, "duration_s": 10.0,
        "controller": {"kind": "koopman_mpc", "model": model},
        "path": {"kind": "hypotrochoid", "c": PATH_C, "period_s": 10.0, "plane": "xy"},
    }
    if disturbed:
        data["disturbances"] = [{"kind": "joint_torque", "torque": TORQUE, "onset_s": 2.0}]
    path = folder / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def arm_facts(urdf: Path) -> dict:
    """The arm's joints, reach, disturbance (Nm) and bar, as the scenario's shares resolve them."""
    from controller.koopman.fitness import closed_loop_bar
    from harness.contract.percent import share_of
    from harness.model.dynamics import pin_robot
    from harness.model.ik import arm_reach
    from harness.model.robots import load_robot

    robot = load_robot(str(urdf))
    reach = arm_reach(pin_robot(robot))[1]
    bar = closed_loop_bar(reach)
    return {"joints": robot.nq, "reach_m": reach, "torque_nm": share_of(TORQUE, float(min(robot.tau_max))),
            "c_m": share_of(PATH_C, reach), "bar_m": bar}


def one_arm(arm: str, trajectories: int, out: Path) -> dict:
    folder = out / arm
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    urdf = folder / ARMS[arm].name
    urdf.write_text(ARMS[arm].read_text())
    row: dict = {"arm": arm, "urdf": str(ARMS[arm].relative_to(ERD)), **arm_facts(urdf)}
    t, p = hil("collect", "--robot", urdf.name, "--trajectories", str(trajectories), "--jobs", "2", "--out", "data",
               cwd=folder)
    if p.returncode != 0:
        return {**row, "error": f"collect: {p.stderr.strip()[-300:]}"}
    row["collect_s"] = t
    t, p = hil("train", "--data", "data", "--model", "momentum", "--out", "model.npz", cwd=folder)
    if p.returncode not in (0, 1):
        return {**row, "error": f"train: {p.stderr.strip()[-300:]}"}
    row["train_s"] = t
    fitness = json.loads((folder / "model.fitness.json").read_text())
    row["fit"] = fitness["fit"]
    row["gain"] = fitness.get("gain", "constant")
    row["constant_reasons"] = (fitness.get("fallback_from") or {}).get("reasons", [])
    row["reasons"] = fitness["reasons"]
    row["gain_ratio"] = [round(g, 2) for g in fitness["gain_ratio"]]
    row["fitness_rmse_m"] = (fitness.get("closed_loop") or {}).get("ee_rmse_m")
    for disturbed in (False, True):
        key = "d2" if disturbed else "d0"
        sc = scenario(folder, arm, urdf.name, "model.npz", disturbed)
        _t, p = hil("run", sc.name, "--out", "runs", cwd=folder)
        row[f"{key}_failed"] = sorted(set(re.findall(r"check FAIL\s+(\w+)", p.stdout)) - {"ee_rmse"})
        m = re.search(r"ee RMSE\s+([0-9.]+) mm", p.stdout)
        row[f"{key}_rmse_m"] = float(m.group(1)) / 1e3 if m else None
        plot = next((folder / "runs").glob(f"{sc.stem}-*/run.svg"), None)
        if plot is not None:
            shutil.copy(plot, out / f"{arm}_{key}.svg")
    return row


def table(rows: list[dict], trajectories: int) -> str:
    from controller.koopman.fitness import CLOSED_LOOP_RMSE_M, SMALL_ARM_M, SMALL_ARM_SHARE

    lines = [f"# A new arm with default settings ({trajectories} trajectories)", "",
             "`bench/new_arm.py`: `hil collect`, `hil train`, `hil run` with nothing but the arm and the folders "
             f"(see its docstring). EE RMSE of a 10 s hypotrochoid (c: {PATH_C} of the reach) around the home pose; "
             f"d2: {TORQUE} of the arm's smallest torque limit on every joint from 2 s. The bar "
             f"(controller.koopman.fitness.closed_loop_bar): {CLOSED_LOOP_RMSE_M * 1e3:g} mm free and under d2, "
             f"{SMALL_ARM_SHARE:.0%} of the reach for an arm under {SMALL_ARM_M:g} m (reach: harness.model.ik.arm_reach, the sum of the distances from joint to joint "
             "to the end effector).", "",
             "| arm | URDF | joints | reach (m) | c (mm) | d2 (Nm) | collect (s) | train + fitness (s) | fitness | "
             "gain | gain ratio per joint | EE RMSE d0 (mm) | EE RMSE d2 (mm) | bar (mm) | met | other checks "
             "failed (d0; d2) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def mm(v):
        return "-" if v is None else f"{v * 1e3:.2f}"

    for r in rows:
        head = (f"| {r['arm']} | {r['urdf']} | {r['joints']} | {r['reach_m']:.3g} | {r['c_m'] * 1e3:.1f} | "
                f"{r['torque_nm']:.3g} |")
        if "error" in r:
            lines.append(f"{head} error: {r['error']} |")
            continue
        ok = all(r[k] is not None and r[k] <= r["bar_m"] for k in ("d0_rmse_m", "d2_rmse_m")) and r["fit"]
        lines.append(f"{head} {r['collect_s']:.0f} | {r['train_s']:.0f} | {'FIT' if r['fit'] else 'UNFIT'} | "
                     f"{r['gain']} | {r['gain_ratio']} | {mm(r['d0_rmse_m'])} | {mm(r['d2_rmse_m'])} | "
                     f"{r['bar_m'] * 1e3:.1f} | {'yes' if ok else 'no'} | "
                     f"{', '.join(r.get('d0_failed', [])) or '-'}; {', '.join(r.get('d2_failed', [])) or '-'} |")
    lines += ["", "Other checks: `observer_settling` asks the GESO's estimate to settle within 1 s of the onset; here it "
              "carries the learned model's pose-dependent error besides the torque and keeps moving along the path "
              "(the UR10's settles after 7 s). `joint_limits` on the SO-101 under d2: 2 Nm on its wrist roll "
              "(4e-5 kg m^2 about its axis at home) throws it past its range before the first answer to the onset "
              "acts, a transient of the arm at 100 Hz that the EE RMSE includes."]
    unfit = [r for r in rows if not r.get("fit", True)]
    if unfit:
        lines += ["", "What the fitness report said of the arms it called unfit:", ""]
        lines += [f"- {r['arm']}: {reason}" for r in unfit for reason in r["reasons"]]
    fell = [r for r in rows if r.get("constant_reasons")]
    if fell:
        lines += ["", "Why `hil train` fell back from the paper's constant gain to the pose-scheduled one:", ""]
        lines += [f"- {r['arm']}: {reason}" for r in fell for reason in r["constant_reasons"]]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", nargs="+", choices=list(ARMS), default=list(ARMS))
    ap.add_argument("--trajectories", type=int, default=60)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "new_arm")
    ap.add_argument("--md", type=Path, default=ROOT / "bench" / "new_arm.md")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for arm in args.arms:
        print(f"{arm}: collect, train, run ...", flush=True)
        rows.append(one_arm(arm, args.trajectories, args.out.resolve()))
        print(json.dumps(rows[-1]), flush=True)
    text = table(rows, args.trajectories)
    print(text)
    args.md.write_text(text)


if __name__ == "__main__":
    main()
