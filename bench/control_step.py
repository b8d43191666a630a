"""Controller step time: decode state, lift, observer, QP update, solve, encode command.

Runs the koopman_mpc controller over a recorded-like sequence of states (the
reference itself, with a small offset so the QP has work to do) and times each
step; beside it the same controller with PIQP solving every step (LinearMpc's
unconstrained-first answer off), the share of steps that needed PIQP, and the
largest torque difference between the two (PIQP's tolerance).

    .venv/bin/python bench/control_step.py [--model-3r FILE] [--model-fr3 FILE] [--ral-model-3r FILE]
                                           [--ral-model-fr3 FILE] [--steps 1000]

Without model files, physics-linearised models of the same shapes stand in
(lifted size N = 2 nq + 1); with trained ones the lifted size is the model's.
The RAL rows (kind ral: the same MPC, its observer off, plus the nonlinear ESO,
M(q) and the saturation filter) run on the explicit-state (nlk) models. The KGP rows (kind kgp: the
same MPC plus the GP mean along the horizon and the online window) run only with a KGP model file
(--kgp-model-3r models/3r_kgp.npz, --kgp-model-fr3 models/fr3_kgp.npz), whose Koopman part is the model.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from controller.kgp import KgpConfig, KgpController  # noqa: E402
from controller.koopman.linearized import linearized_model  # noqa: E402
from controller.koopman.model import load_model  # noqa: E402
from controller.koopman_mpc import (
    KoopmanMpcConfig,  # noqa: E402
    KoopmanMpcController,  # noqa: E402
)
from controller.ral import RalConfig, RalController  # noqa: E402
from harness.contract import wire  # noqa: E402
from harness.contract.paths import Hypotrochoid  # noqa: E402
from harness.model.dynamics import pin_robot  # noqa: E402
from harness.model.ik import joint_reference  # noqa: E402
from harness.model.robots import load_robot  # noqa: E402

CASES = {
    # label: robot, rate, spec options. The first and the last are what scenarios/default.yaml and
    # scenarios/paper/fr3_*_momentum.yaml run; the others show what each choice costs.
    "3R S=20 (default.yaml)": ("serial_3r", 100.0, {"r_weight": 0.01, "du_weight": 0.1}),
    "FR3 S=20, no blocking, eps 1e-6": ("fr3", 200.0, {"k1": 100, "k2": 2000, "r_weight": 0.01, "du_weight": 10.0}),
    "FR3 S=20 blocks 1,1,2,4,4,8, eps 1e-6": ("fr3", 200.0, {"k1": 100, "k2": 2000, "r_weight": 0.01, "du_weight": 10.0,
                                                    "blocks": [1, 1, 2, 4, 4, 8]}),
    "FR3 S=20 blocks, no joint bounds": ("fr3", 200.0, {"k1": 100, "k2": 2000, "r_weight": 0.01, "du_weight": 10.0,
                                                         "blocks": [1, 1, 2, 4, 4, 8], "eps": 1e-4, "joint_limits": False}),
    "FR3 S=20 blocks, eps 1e-4 (paper cells)": ("fr3", 200.0, {"k1": 100, "k2": 2000, "r_weight": 0.01, "du_weight": 10.0,
                                                          "blocks": [1, 1, 2, 4, 4, 8], "eps": 1e-4}),
    # RAL as scenarios/paper/*_ral.yaml run it
    "RAL 3R S=20 (paper cells)": ("serial_3r", 100.0, {"kind": "ral", "r_weight": 0.01, "du_weight": 0.1, "omega": 30.0}),
    "RAL FR3 S=20 blocks, eps 1e-4 (paper cells)": ("fr3", 200.0, {"kind": "ral", "r_weight": 0.01, "du_weight": 10.0,
                                                                  "blocks": [1, 1, 2, 4, 4, 8], "eps": 1e-4,
                                                                  "omega": 45.0}),
    # KGP as scenarios/paper/*_kgp.yaml run it
    "KGP 3R S=20 (paper cells)": ("serial_3r", 100.0, {"kind": "kgp", "r_weight": 0.01, "du_weight": 0.1}),
    "KGP FR3 S=20 blocks, eps 1e-4 (paper cells)": ("fr3", 200.0, {"kind": "kgp", "r_weight": 0.01, "du_weight": 10.0,
                                                                  "blocks": [1, 1, 2, 4, 4, 8], "eps": 1e-4,
                                                                  "window_noise": 10.0}),
}


def run_case(robot_name: str, rate: float, opts: dict, model_file: str | None, steps: int,
             unconstrained_first: bool = True) -> dict:
    robot = load_robot(robot_name)
    dt = 1.0 / rate
    t = np.arange(steps + 1) * dt
    centre = (0.55, 0.0, 0.25) if robot_name == "serial_3r" else None
    ref = joint_reference(robot, Hypotrochoid(c=0.05, period_s=10.0, centre=centre), t)
    opts = dict(opts)
    kind = opts.pop("kind", "koopman_mpc")
    state = "nlk" if kind == "ral" else "momentum"
    if kind != "kgp":
        model = load_model(model_file, robot_name, dt) if model_file else linearized_model(robot, ref.q[0], dt, state)
    if kind == "kgp":  # the file's Koopman part and GP: KgpController loads both
        ctrl = KgpController(KgpConfig(model=model_file, **opts), pin_robot(robot), ref, dt)
        model, mpc = ctrl.model, ctrl.mpc
    elif kind == "ral":
        ctrl = RalController(RalConfig(model="-", **opts), pin_robot(robot), ref, dt, model=model)
        mpc = ctrl.base.mpc
    else:
        ctrl = KoopmanMpcController(KoopmanMpcConfig(model="-", **opts), pin_robot(robot), ref, dt, model=model)
        mpc = ctrl.mpc
    mpc.unconstrained_first = unconstrained_first
    names = robot.joint_names
    step_s, by_piqp, us = [], 0, []
    rng = np.random.default_rng(0)
    for k in range(steps):
        q = ref.q[k] + 1e-3 * rng.standard_normal(robot.nq)
        payload = wire.JointState(k, names, q, ref.dq[k], np.zeros(robot.nq)).encode()
        t0 = time.perf_counter()
        st = wire.JointState.decode(payload)
        u = ctrl.step(st.position, st.velocity, None, None, None, k=k)
        wire.TorqueCommand(st.stamp_ns, k, u).encode()
        step_s.append(time.perf_counter() - t0)
        by_piqp += ctrl.mpc_last.piqp
        us.append(u.copy())
    a = lambda v: np.asarray(v[50:]) * 1e3  # noqa: E731  (first steps warm caches)
    return {"N": model.N, "vars": mpc.nv, "step": a(step_s),
            "fallbacks": sum(1 for e in ctrl.events if e[0] == "solver_fallback"),
            "piqp_share": by_piqp / steps, "u": np.array(us)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model-3r")
    ap.add_argument("--model-fr3")
    ap.add_argument("--ral-model-3r", help="the RAL rows' 3R model (an nlk model, e.g. models/3r_ral.npz)")
    ap.add_argument("--ral-model-fr3", help="the RAL rows' FR3 model (e.g. models/fr3_ral.npz)")
    ap.add_argument("--kgp-model-3r", help="the KGP rows' 3R model (models/3r_kgp.npz); without it they are skipped")
    ap.add_argument("--kgp-model-fr3", help="the KGP rows' FR3 model (models/fr3_kgp.npz)")
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args()
    print("| case | N | QP vars | step p50 (ms) | step p99 (ms) | PIQP every step: p50 (ms) | p99 (ms) | "
          "p50 ratio | steps PIQP solved | max abs torque diff (Nm) | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for label, (robot, rate, opts) in CASES.items():
        if opts.get("kind") == "kgp":
            model = args.kgp_model_3r if robot == "serial_3r" else args.kgp_model_fr3
            if model is None:
                continue  # a KGP row needs its GP: no stand-in
        elif opts.get("kind") == "ral":
            model = args.ral_model_3r if robot == "serial_3r" else args.ral_model_fr3
        else:
            model = args.model_3r if robot == "serial_3r" else args.model_fr3
        r = run_case(robot, rate, opts, model, args.steps)
        full = run_case(robot, rate, opts, model, args.steps, unconstrained_first=False)
        p = lambda v, q: np.percentile(v, q)  # noqa: E731
        diff = float(np.max(np.abs(r["u"] - full["u"])))
        print(f"| {label} | {r['N']} | {r['vars']} | {p(r['step'], 50):.3f} | {p(r['step'], 99):.3f} | "
              f"{p(full['step'], 50):.3f} | {p(full['step'], 99):.3f} | {p(full['step'], 50) / p(r['step'], 50):.1f} | "
              f"{100 * r['piqp_share']:.0f} % | {diff:.1e} | {r['fallbacks']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
