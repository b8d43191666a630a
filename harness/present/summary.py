"""The one-screen summary ``hil run`` prints."""

from __future__ import annotations

from collections import Counter
from harness.contract.criteria import SUCCESS
from harness.evaluate.results import RepeatResult, RunResult
from harness.evaluate.verdict import SKIP


def format_summary(r: RunResult) -> str:
    m = r.metrics
    sc = r.scenario
    verdict = "PASS" if r.passed else "FAIL"
    expect = "" if sc.expect == SUCCESS else f", expected {sc.expect}"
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
        if c.verdict != SKIP:
            lines.append(f"  check {c.line()}")
    skipped = [c.name for c in r.checks if c.verdict == SKIP]
    if skipped:
        lines.append(f"  skipped          {', '.join(skipped)} (no limit or no data for them; hil check LOG says why)")
    for p in r.problems:
        lines.append("  problem          " + p.replace("\n", "\n                   "))
    lines.append(f"  log              {r.log_path}")
    if r.plot_path:
        lines.append(f"  plot             {r.plot_path}")
    return "\n".join(lines)


REPEAT_METRICS = [("ee_rmse_m", "ee RMSE", 1e3, "mm"), ("ee_max_err_m", "ee max error", 1e3, "mm"),
                  ("joint_rmse_rad", "joint RMSE", 1.0, "rad"), ("latency_p99_ms", "latency p99", 1.0, "ms"),
                  ("drops", "drops", 1.0, "")]


def pass_rate_text(passes: int, runs: int, interval: tuple[float, float]) -> str:
    """'2/3 passed (67 %, 95 % interval 21-94 %)': the rate with how much N says beside it."""
    lo, hi = interval
    return f"{passes}/{runs} passed ({100 * passes / runs:.0f} %, 95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"


def format_repeat(res: RepeatResult) -> str:
    """The repeats' screen: the pass rate and its interval, the verdict against min_pass_rate, each key metric's
    median and range, one line per run, whether one seed's lockstep runs were identical."""
    sc = res.scenario
    word = "PASS" if res.passed else "FAIL"
    seeds = f"seeds {res.seeds[0]}..{res.seeds[-1]}" if sc.repeat_seeds == "derived" else f"seed {res.seeds[0]} each"
    lines = [f"{word}  {sc.name}  x{res.n} ({sc.clock}, {seeds}, controller {sc.controller.kind})",
             f"  pass rate        {pass_rate_text(res.passes, res.n, res.interval)}; needs {100 * sc.min_pass_rate:g} %",
             f"  verdict          {res.verdict.upper()}"]
    if res.identical is not None:
        lines.append("  identical        " + ("yes: every channel's content digest is the same in every run"
                                            if res.identical else f"NO: {', '.join(res.differing)} differ"))
    spread = res.spread()
    for key, title, scale, unit in REPEAT_METRICS:
        s = spread.get(key)
        if s is not None:
            lines.append(f"  {title:16} median {s.median * scale:.4g} {unit} (range {s.low * scale:.4g}..{s.high * scale:.4g})")
    for i, (r, seed) in enumerate(zip(res.runs, res.seeds)):
        failed = next((c.line() for c in r.checks if not c.passed), "")
        lines.append(f"  run {i + 1:<3} seed {seed:<6} {'pass' if r.passed else 'FAIL'}  {r.verdict:10} {r.run_dir}"
                     + (f"\n                   {failed}" if failed else ""))
    for p in res.problems:
        lines.append("  problem          " + p.replace("\n", "\n                   "))
    lines.append(f"  runs             {res.run_dir}")
    return "\n".join(lines)
