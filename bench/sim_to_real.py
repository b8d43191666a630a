"""How far a sim verdict carries to the arm, before and after calibrating the sim from the arm's own logs.

    .venv/bin/python bench/sim_to_real.py [--configs default,heavy,friction_payload] [--out bench/out/sim_to_real]

franka-sim stands for the arm, built with a known truth per configuration (fr3_bridge/emulator.py build-mjcf:
rotor inertia, damping, Coulomb friction, a payload at the flange). Per configuration, one after the other:

1. on the emulator through the bridge: ``scenarios/calibrate_fr3.yaml`` (the fitting run) and the same
   excitation at other frequencies (the validation run), then the FR3 scenarios as a lab runs them
   (``robot: fr3``: computed torque and the paper's Koopman MPC);
2. ``hil calibrate`` of the fitting run, validated on the other: the fitted values against the truth, and the
   calibration's wall time;
3. ``hil compare --replay``'s figure of merit on the validation run: the worst joint's median error 0.5 s after
   each start, through the plain FR3 model and through the calibrated one;
4. the FR3 scenarios' EE RMSE on the uncalibrated sim (``robot: fr3``), on the calibrated sim (``robot:
   fr3_lab.yaml``, the twin) and on the emulator with the twin's file (the same scenario file on both plants),
   and whether the twin's verdicts equal the emulator's (``hil compare``).

The targets: the replay error at 0.5 s falls >= 10x; the twin's EE RMSE within 20 % of the emulator's, with the
same verdicts. Prints a table per configuration and writes ``OUT/sim_to_real.json``. Needs the emulator's venv
(``make fr3-emulator-env``); about 5 min per configuration on 2 cores. Run it alone: the realtime runs are
timing-sensitive.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fr3_bridge.emulator_process import EMU_PYTHON, LAUNCHER, Emulator  # noqa: E402
from harness.contract.robot_file import robot_file  # noqa: E402
from harness.evaluate.compare import compare_logs, replay_errors  # noqa: E402
from harness.log.reader import read_log  # noqa: E402
from harness.model.robots import load_robot  # noqa: E402
from harness.run.runner import run_scenario  # noqa: E402

# the truths (build-mjcf's flags); "default" is the emulator make test builds
CONFIGS: dict[str, dict] = {
    "default": {"armature": 0.3, "damping": 5.0},
    "heavy": {"armature": 0.6, "damping": 5.0},
    "friction_payload": {"armature": 0.1, "damping": 2.0, "frictionloss": 0.3, "payload_mass": 1.0,
                         "payload_com": (0.0, 0.0, 0.05)},
}
SCENARIOS = {"computed_torque": "fr3_hypotrochoid.yaml", "koopman_mpc": "fr3_hypotrochoid_koopman.yaml"}
HORIZON_S = 0.5


def build_truth(name: str, truth: dict, out: Path) -> Path:
    path = out / f"truth_{name}.xml"
    args = [str(EMU_PYTHON), str(LAUNCHER), "build-mjcf", "--out", str(path)]
    for key, value in truth.items():
        flag = "--" + key.replace("_", "-")
        args += [flag, *map(str, value)] if isinstance(value, tuple) else [flag, str(value)]
    subprocess.run(args, check=True, capture_output=True, timeout=300)
    return path


def scenario_copy(base: str, out: Path, name: str, **fields) -> Path:
    data = yaml.safe_load((ROOT / "scenarios" / base).read_text())
    if "model" in data.get("controller", {}):
        data["controller"]["model"] = str((ROOT / "scenarios" / data["controller"]["model"]).resolve())
    data.update(name=name, **fields)
    path = out / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def calibrate(fit: Path, val: Path, out: Path) -> tuple[Path, float, str]:
    lab = out / "fr3_lab.yaml"
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "calibrate", str(fit), "--validate", str(val),
                        "--robot", "fr3", "--out", str(lab)], capture_output=True, text=True, timeout=3600)
    wall = time.monotonic() - t0
    if p.returncode != 0:
        raise SystemExit(f"hil calibrate failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return lab, wall, p.stdout


def worst_median(log_path: Path, robot) -> float:
    rep = replay_errors(read_log(log_path), robot, horizons_s=(HORIZON_S,))
    return float(rep.median[0].max())


def one_config(name: str, truth: dict, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    mjcf = build_truth(name, truth, out)
    emu = Emulator(out / "franka-sim.log", comm_constraints=False, mjcf=mjcf)
    row: dict = {"config": name, "truth": truth}
    try:
        ip = emu.ip
        fit_sc = ROOT / "scenarios" / "calibrate_fr3.yaml"
        base = yaml.safe_load(fit_sc.read_text())
        val_sc = scenario_copy("calibrate_fr3.yaml", out, "calibrate_fr3_val",
                               path={**base["path"], "freq_hz": [f * 1.3 for f in base["path"]["freq_hz"]]})
        fit = run_scenario(fit_sc, out=out / "emulator", plant="fr3", robot_ip=ip)
        val = run_scenario(val_sc, out=out / "emulator", plant="fr3", robot_ip=ip)
        lab, wall, said = calibrate(fit.log_path, val.log_path, out)
        row["calibration_s"] = round(wall, 1)
        row["fitted"] = robot_file(str(lab)).dynamics.model_dump(exclude={"intervals", "fitted_from"})
        row["replay_worst_median_mrad"] = {"plain": 1e3 * worst_median(val.log_path, load_robot("fr3")),
                                           "calibrated": 1e3 * worst_median(val.log_path, load_robot(str(lab)))}
        row["scenarios"] = {}
        for ctl, base_name in SCENARIOS.items():
            plain = scenario_copy(base_name, out, f"{ctl}_plain")
            twin = scenario_copy(base_name, out, f"{ctl}_twin", robot=str(lab))
            emu_plain = run_scenario(plain, out=out / "emulator", plant="fr3", robot_ip=ip)
            emu_twin = run_scenario(twin, out=out / "emulator", plant="fr3", robot_ip=ip)
            sim_plain = run_scenario(plain, out=out / "sim", plant="sim")
            sim_twin = run_scenario(twin, out=out / "sim", plant="sim")
            cmp = compare_logs(read_log(emu_twin.log_path), read_log(sim_twin.log_path))
            row["scenarios"][ctl] = {
                "emulator_mm": 1e3 * emu_plain.metrics["ee_rmse_m"], "sim_mm": 1e3 * sim_plain.metrics["ee_rmse_m"],
                "emulator_twin_mm": 1e3 * emu_twin.metrics["ee_rmse_m"],
                "sim_twin_mm": 1e3 * sim_twin.metrics["ee_rmse_m"],
                "verdicts_agree": cmp.agree, "disagree": [v.name for v in cmp.disagreements]}
    finally:
        emu.stop()
    return row


def recovery(truth: dict, fitted: dict) -> dict[str, str]:
    """Per fitted kind, the worst joint's error against the truth (relative; the payload's centre in mm)."""
    out = {}
    for key in ("armature", "damping", "frictionloss"):
        true = float(truth.get(key, 0.0))
        values = fitted.get(key) or []
        if values:
            err = max(abs(v - true) for v in values)
            out[key] = f"{100 * err / true:.2g} %" if true else f"{err:.2g} (truth 0)"
    mass = float(truth.get("payload_mass", 0.0))
    pay = fitted.get("payload") or {"mass": 0.0, "com": [0.0, 0.0, 0.0]}
    out["payload mass"] = f"{100 * abs(pay['mass'] - mass) / mass:.2g} %" if mass else f"{pay['mass']:.2g} kg (truth 0)"
    if mass:
        com = truth.get("payload_com", (0.0, 0.0, 0.0))
        out["payload com"] = f"{1e3 * max(abs(a - b) for a, b in zip(pay['com'], com)):.2g} mm"
    return out


def table(row: dict) -> str:
    lines = [f"== {row['config']}: truth {row['truth']}"]
    fitted = row.get("fitted", {})
    for key in ("armature", "damping", "frictionloss"):
        if fitted.get(key) is not None:
            lines.append(f"  fitted {key:<13} {' '.join(f'{v:.3g}' for v in fitted[key])}")
    if fitted.get("payload"):
        lines.append(f"  fitted payload       {fitted['payload']}")
    lines.append(f"  fitted delay_ms      {fitted.get('delay_ms')}")
    worst = recovery(row["truth"], fitted)
    lines.append("  worst error against the truth: " + ", ".join(f"{k} {v}" for k, v in worst.items()))
    rep = row["replay_worst_median_mrad"]
    ratio = rep["plain"] / rep["calibrated"] if rep["calibrated"] else float("inf")
    lines.append(f"  replay at {HORIZON_S:g} s, worst joint median: plain {rep['plain']:.1f} mrad -> calibrated "
                 f"{rep['calibrated']:.1f} mrad ({ratio:.1f}x; target >= 10x: {'ok' if ratio >= 10 else 'MISSED'})")
    lines.append(f"  calibration {row['calibration_s']:.0f} s")
    lines.append(f"  {'EE RMSE mm':<18} {'emulator':>9} {'sim':>9} {'emu twin':>9} {'sim twin':>9} {'twin/emu':>9}  verdicts")
    for ctl, s in row["scenarios"].items():
        rel = s["sim_twin_mm"] / s["emulator_twin_mm"]
        ok = abs(rel - 1) <= 0.2 and s["verdicts_agree"]
        lines.append(f"  {ctl:<18} {s['emulator_mm']:9.2f} {s['sim_mm']:9.2f} {s['emulator_twin_mm']:9.2f} "
                     f"{s['sim_twin_mm']:9.2f} {rel:9.2f}  {'same' if s['verdicts_agree'] else 'DIFFER ' + ','.join(s['disagree'])}"
                     f"  {'ok' if ok else 'MISSED'}")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of {', '.join(CONFIGS)}")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "sim_to_real")
    args = p.parse_args()
    names = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        print(f"--configs: unknown {unknown}; known: {', '.join(CONFIGS)}", file=sys.stderr)
        return 2
    rows = []
    for name in names:
        print(f"[{name}] emulator runs, calibration, sim runs ...", file=sys.stderr, flush=True)
        rows.append(one_config(name, CONFIGS[name], args.out / name))
        print(table(rows[-1]), flush=True)
    (args.out / "sim_to_real.json").write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
