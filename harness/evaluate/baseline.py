"""Regression baselines: each scenario's metrics from a good run, and what counts as worse.

Every metric here is "lower is better". A new value is a regression when it
exceeds ``old + max(abs, rel * |old|)``; errors get a relative tolerance,
counts an absolute one. A baseline file (JSON) carries its tolerances, so the
numbers and the slack they were judged with are versioned together; a suite's
``tolerances`` override both.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from harness.evaluate.metrics import json_safe
from harness.log.provenance import git_commit


@dataclass(frozen=True)
class Tolerance:
    rel: float = 0.0
    abs: float = 0.0

    def allowed(self, old: float) -> float:
        return old + max(self.abs, self.rel * abs(old))


DEFAULT_TOLERANCES: dict[str, Tolerance] = {
    "ee_rmse_m": Tolerance(rel=0.05, abs=1e-7),
    "ee_max_err_m": Tolerance(rel=0.10, abs=1e-7),
    "joint_rmse_rad": Tolerance(rel=0.05, abs=1e-8),
    "latency_p99_ms": Tolerance(rel=0.25, abs=0.5),
    "drops": Tolerance(abs=0),
    "state_drops": Tolerance(abs=0),
    "command_drops": Tolerance(abs=0),
    "unanswered_states": Tolerance(abs=0),
    "events_error": Tolerance(abs=0),
    "events_warn": Tolerance(abs=0),
}


@dataclass
class Regression:
    scenario: str
    metric: str
    baseline: float | None
    value: float | None
    allowed: float | None

    def __str__(self) -> str:
        return f"{self.metric}: {_fmt(self.value)} > allowed {_fmt(self.allowed)} (baseline {_fmt(self.baseline)})"


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.6g}" if isinstance(v, float) else str(v)


@dataclass
class Baseline:
    scenarios: dict[str, dict[str, float]]
    tolerances: dict[str, Tolerance]
    suite: str = ""
    written_at: str = ""
    git_commit: str = ""


def tolerances_from(raw: dict[str, dict[str, float]] | None, base: dict[str, Tolerance] | None = None) -> dict[str, Tolerance]:
    out = dict(base or DEFAULT_TOLERANCES)
    for k, v in (raw or {}).items():
        out[k] = Tolerance(rel=float(v.get("rel", 0.0)), abs=float(v.get("abs", 0.0)))
    return out


def load_baseline(path: str | Path) -> Baseline:
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"baseline {path}: cannot read: {exc.strerror}") from None
    except ValueError as exc:
        raise ValueError(f"baseline {path}: not JSON: {exc}") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("scenarios"), dict):
        raise ValueError(f"baseline {path}: expected an object with a 'scenarios' mapping")
    return Baseline(raw["scenarios"], tolerances_from(raw.get("tolerances")), raw.get("suite", ""),
                    raw.get("written_at", ""), raw.get("git_commit", ""))


def _num(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


def compare(scenario: str, metrics: dict, baseline: Baseline, tolerances: dict[str, Tolerance]) -> list[Regression] | None:
    """What got worse for one scenario; None when the baseline has no entry for it."""
    old_m = baseline.scenarios.get(scenario)
    if old_m is None:
        return None
    out = []
    for metric, tol in sorted(tolerances.items()):
        if metric not in old_m:
            continue
        old, new = _num(old_m[metric]), _num(metrics.get(metric))
        if old is None:
            continue
        if new is None:
            out.append(Regression(scenario, metric, old, None, tol.allowed(old)))
        elif new > tol.allowed(old):
            out.append(Regression(scenario, metric, old, new, tol.allowed(old)))
    return out


def write_baseline(path: str | Path, suite: str, per_scenario: dict[str, dict], tolerances: dict[str, Tolerance]) -> Path:
    path = Path(path)
    keep = {s: {k: v for k, v in sorted(json_safe(m).items()) if k in tolerances} for s, m in sorted(per_scenario.items())}
    doc = {"suite": suite, "written_at": _dt.datetime.now().isoformat(timespec="seconds"), "git_commit": git_commit(),
           "tolerances": {k: asdict(t) for k, t in sorted(tolerances.items())}, "scenarios": keep}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path
