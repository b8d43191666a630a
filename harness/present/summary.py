"""The one-screen summary ``hil run`` prints."""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # type names only: present never imports run (harness/__init__.py)
    from harness.run.runner import RunResult


def format_summary(r: RunResult) -> str:
    m = r.metrics
    sc = r.scenario
    verdict = "PASS" if r.passed else "FAIL"
    expect = "" if sc.expect == "success" else f", expected {sc.expect}"
    lines = [
        f"{verdict}  {sc.name}  ({sc.robot_label}, {sc.plant} plant, {sc.clock}, {sc.duration_s:g} s at {sc.control_rate_hz:g} Hz, "
        f"seed {sc.seed}, controller {sc.controller.kind})",
        f"  verdict          {r.verdict.upper()}{expect}",
        f"  outcome          {r.outcome}",
        f"  ee RMSE          {m.get('ee_rmse_m', float('nan')) * 1e3:8.3f} mm",
        f"  ee max error     {m.get('ee_max_err_m', float('nan')) * 1e3:8.3f} mm",
        f"  joint RMSE       {m.get('joint_rmse_rad', float('nan')):8.5f} rad",
        f"  latency p50/p99  {m.get('latency_p50_ms', float('nan')):8.3f} / {m.get('latency_p99_ms', float('nan')):.3f} ms",
        f"  drops            {m.get('drops', 0)} (states {m.get('state_drops', 0)}, commands {m.get('command_drops', 0)})",
    ]
    if m.get("command_duplicates") or m.get("commands_unusable"):  # answers that are no drop: rules answered_once, command_shape
        lines.append(f"  not drops        {m.get('command_duplicates', 0)} duplicate answer(s), "
                     f"{m.get('commands_unusable', 0)} unusable command(s)")
    kinds = Counter(f"{e.kind}({e.severity})" for e in r.events)
    lines.append("  events           " + (", ".join(f"{k} x{n}" for k, n in sorted(kinds.items())) or "none"))
    for c in r.checks:
        if c.verdict != "skip":
            lines.append(f"  check {c.line()}")
    skipped = [c.name for c in r.checks if c.verdict == "skip"]
    if skipped:
        lines.append(f"  skipped          {', '.join(skipped)} (no limit or no data for them; hil check LOG says why)")
    for p in r.problems:
        lines.append("  problem          " + p.replace("\n", "\n                   "))
    lines.append(f"  log              {r.log_path}")
    if r.plot_path:
        lines.append(f"  plot             {r.plot_path}")
    return "\n".join(lines)
