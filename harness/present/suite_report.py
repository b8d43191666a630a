"""A suite's reports: ``index.html`` for people, ``junit.xml`` for CI, ``summary.json`` for tools."""

from __future__ import annotations

import html
import json
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from harness.evaluate.checks import ERROR, FAIL

if TYPE_CHECKING:  # type names only: present never imports run (harness/__init__.py)
    from harness.run.executor import JobResult, SuiteResult

# metric key, column title, scale, format
COLUMNS = [
    ("ee_rmse_m", "EE RMSE (mm)", 1e3, "{:.3f}"),
    ("ee_max_err_m", "EE max (mm)", 1e3, "{:.3f}"),
    ("joint_rmse_rad", "joint RMSE (mrad)", 1e3, "{:.3f}"),
    ("latency_p99_ms", "latency p99 (ms)", 1.0, "{:.2f}"),
    ("drops", "drops", 1, "{:d}"),
    ("max_abs_torque_nm", "max |tau| (Nm)", 1.0, "{:.1f}"),
]


def _metric(r: JobResult, key: str, scale, fmt: str) -> str:
    v = r.metrics.get(key)
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "&ndash;"
    return fmt.format(v * scale if isinstance(scale, float) else int(v))


def _rel(p: str | None, out: Path) -> str | None:
    if not p:
        return None
    return os.path.relpath(Path(p).resolve(), out.resolve())


def _verdict(r: JobResult) -> tuple[str, str]:
    if r.verdict == ERROR:
        return "ERROR", "error"
    if r.verdict == FAIL:
        return ("FAIL + REGRESSED" if r.regressions else "FAIL"), "fail"
    if r.regressions:
        return "REGRESSED", "fail"
    return "PASS", "pass"


CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em;margin-bottom:.2em} .sub{color:#555;margin-bottom:1em}
table{border-collapse:collapse;font-size:.9em} th,td{border:1px solid #ccc;padding:4px 8px;vertical-align:top}
th{background:#f2f2f2;text-align:left} td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.pass td.v{background:#d9f2d9;color:#145214;font-weight:600}
tr.fail td.v{background:#f8d7d7;color:#7a1010;font-weight:600}
tr.error td.v{background:#ffe9b3;color:#6b4b00;font-weight:600}
ul{margin:0;padding-left:1.1em} pre{margin:0;max-width:38em;white-space:pre-wrap;font-size:.85em}
img{border:1px solid #ddd} .links a{margin-right:.5em} .worse{color:#7a1010}
"""


def _row(r: JobResult, out: Path) -> str:
    label, cls = _verdict(r)
    cells = [f"<td><b>{html.escape(r.id)}</b><br><small>{html.escape(r.outcome or '')}"
             f" {r.wall_s:.1f} s</small></td>", f'<td class="v">{label}</td>']
    cells += [f'<td class="num">{_metric(r, k, s, f)}</td>' for k, _t, s, f in COLUMNS]
    notes = []
    for c in r.failed_checks:
        notes.append(f"<li>check: {html.escape(c['message'])}</li>")
    for g in r.regressions:
        notes.append(f'<li class="worse">worse: {html.escape(g["text"])}</li>')
    for p in r.problems:
        notes.append(f"<li>problem: <pre>{html.escape(p)}</pre></li>")
    if r.error:
        notes.append(f"<li>could not run:<pre>{html.escape(r.error)}</pre></li>")
    if not notes:
        n = len(r.checks)
        base = {"compared": "matches the baseline", "new": "not in the baseline yet", "none": "no baseline"}[r.baseline]
        notes.append(f"<li>{n} check(s) passed; {base}</li>")
    cells.append(f"<td><ul>{''.join(notes)}</ul></td>")
    plot = _rel(r.plot_path, out)
    cells.append(f'<td><a href="{html.escape(plot)}"><img src="{html.escape(plot)}" width="200" alt="plot"></a></td>'
                 if plot else "<td>&ndash;</td>")
    links = []
    for label_, p in (("log", r.log_path), ("metrics", r.run_dir and str(Path(r.run_dir) / "metrics.json")),
                      ("plant", r.run_dir and str(Path(r.run_dir) / "plant.log")),
                      ("controller", r.run_dir and str(Path(r.run_dir) / "controller.log")),
                      ("stderr", str(out / "jobs" / f"{r.id}.stderr.txt"))):
        rel = _rel(p, out) if p and Path(p).exists() else None
        if rel:
            links.append(f'<a href="{html.escape(rel)}">{label_}</a>')
    cells.append(f'<td class="links">{" ".join(links)}</td>')
    return f'<tr class="{cls}">' + "".join(cells) + "</tr>"


def write_html(res: SuiteResult) -> Path:
    c = res.counts()
    head = "".join(f"<th>{t}</th>" for t in ["scenario", "verdict", *(t for _k, t, _s, _f in COLUMNS),
                                               "failed checks / regressions", "plot", "files"])
    base = f"baseline {html.escape(res.baseline_path)}" if res.baseline_path else "no baseline"
    if res.baseline_written:
        base += " (rewritten by this run)"
    verdict = "INTERRUPTED" if res.interrupted else "PASSED" if res.passed else "FAILED"
    if res.interrupted:
        base += f"; stopped by a signal: {res.not_run} scenario(s) not run"
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>suite {html.escape(res.name)}: {verdict}</title>
<style>{CSS}</style></head><body>
<h1>suite {html.escape(res.name)}: {verdict}</h1>
<div class="sub">{c['passed']}/{c['total']} passed, {c['failed']} failed checks, {c['regressed']} regressed, {c['errors']} could not run;
{res.wall_s:.0f} s wall time with {res.jobs} worker(s); started {html.escape(res.started_at)}; {base}</div>
<table><tr>{head}</tr>
{''.join(_row(r, res.out) for r in res.results)}
</table></body></html>
"""
    p = res.out / "index.html"
    p.write_text(doc)
    return p


def write_junit(res: SuiteResult) -> Path:
    c = res.counts()
    ts = ET.Element("testsuite", name=res.name, tests=str(c["total"]), failures=str(c["total"] - c["passed"] - c["errors"]),
                    errors=str(c["errors"]), time=f"{res.wall_s:.3f}", timestamp=res.started_at)
    for r in res.results:
        tc = ET.SubElement(ts, "testcase", classname=f"suite.{res.name}", name=r.id, time=f"{r.wall_s:.3f}")
        if r.verdict == ERROR:
            e = ET.SubElement(tc, "error", message=(r.error.splitlines() or ["could not run"])[0][:200], type="RunError")
            e.text = r.error
            continue
        bad = [f"check: {ch['message']}" for ch in r.failed_checks] + [f"problem: {p}" for p in r.problems]
        bad += [f"regression: {g['text']}" for g in r.regressions]
        if bad:
            kind = "CheckFailure" if r.verdict == FAIL else "Regression"
            f = ET.SubElement(tc, "failure", message=bad[0][:200], type=kind)
            f.text = "\n".join(bad)
        out = ET.SubElement(tc, "system-out")
        out.text = "\n".join([f"log: {r.log_path}", *(f"{k} = {v}" for k, v in sorted(r.metrics.items()))])
    p = res.out / "junit.xml"
    ET.ElementTree(ts).write(p, encoding="utf-8", xml_declaration=True)
    return p


def write_summary(res: SuiteResult) -> Path:
    doc = {"suite": res.name, "passed": res.passed, "counts": res.counts(), "wall_s": res.wall_s, "jobs": res.jobs,
           "started_at": res.started_at, "baseline": res.baseline_path, "baseline_written": res.baseline_written,
           "interrupted": res.interrupted, "not_run": res.not_run,
           "scenarios": [asdict(r) for r in res.results]}
    p = res.out / "summary.json"
    p.write_text(json.dumps(doc, indent=2))
    return p


def write_reports(res: SuiteResult) -> None:
    write_summary(res)
    write_junit(res)
    write_html(res)
