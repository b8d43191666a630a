"""What a model file holds, as text for people (``hil info MODEL.npz``): numpy only, no torch."""

from __future__ import annotations

import json
from pathlib import Path

from controller.koopman.model import load_model

GAIN_WORDS = {"constant": "constant (the paper's: one A at every pose)",
              "scheduled": "scheduled (q rows dt M(q)^-1 at the pose; p and lifted rows learned)"}


def describe_model(path: str | Path) -> str:
    """The model's kind, state, input gain and why, robot, rate and sizes, and its fitness report if one is
    beside it (MODEL.fitness.json, written by hil train)."""
    path = Path(path)
    m = load_model(path)  # ModelFileError names the file and what is wrong with it
    meta = m.meta
    lines = [f"model {path}: {m.kind} ({m.state} state x = "
             f"{'[q, M(q) dq]' if m.state == 'momentum' else '[q, dq]'}) for robot {m.robot!r}",
             f"  rate       {1 / m.dt:g} Hz (dt {m.dt:g} s), {m.m} joints, lifted size N = {m.N}, "
             f"{m.param_count()} parameters"]
    if m.state == "momentum":
        lines.append(f"  input gain {GAIN_WORDS[m.gain]}")
        for reason in meta.get("gain_fallback_from") or []:
            lines.append(f"    chosen by hil train because the constant one was unfit: {reason}")
    if "best_epoch" in meta:
        of = f" of {meta['epochs_run']}" if "epochs_run" in meta else ""
        lines.append(f"  trained    best epoch {meta['best_epoch']}{of}, validation loss "
                     f"{meta.get('best_val', float('nan')):.4g}, data {str(meta.get('data_hash', '?'))[:12]}")
    report = path.with_suffix(".fitness.json")
    if report.is_file():
        try:
            f = json.loads(report.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            lines.append(f"  fitness    {report}: unreadable ({exc})")
        else:
            lines.append(f"  fitness    {'FIT' if f.get('fit') else 'UNFIT'} ({report.name})")
            cl = f.get("closed_loop") or {}
            if "ee_rmse_m" in cl:
                lines.append(f"    closed-loop EE RMSE {cl['ee_rmse_m'] * 1e3:.2f} mm")
            lines.extend(f"    unfit: {r}" for r in f.get("reasons", []))
    return "\n".join(lines)
