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

from harness.evaluate.verdict import ERROR, FAIL, SKIP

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


def _grade(r: JobResult) -> str:
    """The run's own verdict beside the job's: FAILURE, expected."""
    if not r.run_verdict:
        return ""
    return html.escape(r.run_verdict.upper() + ("" if r.expect == "success" else f", expected {r.expect}"))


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
.retry{background:#ffe9b3;color:#6b4b00;font-size:.8em;padding:0 4px;border-radius:3px}
"""


def _row(r: JobResult, out: Path) -> str:
    label, cls = _verdict(r)
    retry = (f' <span class="retry" title="a worker died while running it; run again on another">RETRIED: '
             f'attempt {r.attempts}</span>' if r.attempts > 1 else "")
    where = f" on {html.escape(r.worker)}" if r.worker and r.worker != "local" else ""
    cells = [f'<td data-scenario="{html.escape(r.id)}"><b>{html.escape(r.id)}</b>{retry}<br><small>'
             f"{html.escape(r.outcome or '')} {r.wall_s:.1f} s{where}</small></td>",
             f'<td class="v">{label}<br><small>{_grade(r)}</small></td>']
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
    if res.lost:
        verdict = "INCOMPLETE"
        base += f"; {html.escape(res.lost)}: {res.not_run} scenario(s) not run (hil suite --resume {html.escape(str(res.out))})"
    if res.cluster:
        base += f"; on the Dask scheduler {html.escape(res.cluster)}"
    if res.resumed_from:
        base += "; resumed (kept what an earlier run finished)"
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


def _shown(c: dict) -> str:
    v = c.get("value")
    return "no data" if v is None else f"{v:.6g} {c.get('unit') or ''}".strip()


def _properties(parent: ET.Element, pairs: dict) -> None:
    props = ET.SubElement(parent, "properties")
    for k, v in pairs.items():
        ET.SubElement(props, "property", name=k, value=str(v))


def _job_suite(root: ET.Element, res: SuiteResult, r: JobResult) -> None:
    """One testsuite per scenario: a testcase per check and criterion (expected and actual values as
    properties), one for the scenario's expectation, one for the baseline when compared."""
    ts = ET.SubElement(root, "testsuite", name=r.id, time=f"{r.wall_s:.3f}", timestamp=res.started_at)
    _properties(ts, {"verdict": r.run_verdict, "expect": r.expect, "outcome": r.outcome, "log": r.log_path or "",
                     "scenario": r.scenario_path, "attempts": r.attempts, "worker": r.worker})
    cls = f"suite.{res.name}.{r.id}"
    counts = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}

    def case(name: str) -> ET.Element:
        counts["tests"] += 1
        return ET.SubElement(ts, "testcase", classname=cls, name=name, time="0")

    if r.verdict == ERROR:
        e = ET.SubElement(case("run"), "error", message=(r.error.splitlines() or ["could not run"])[0][:200],
                          type="HarnessError")
        e.text = "\n".join([r.error, *r.problems]).strip()
        counts["errors"] += 1
    # a scenario that must fail fails its criteria on purpose: its expectation is the test, not each of them
    must_fail = r.expect == "failure"
    for c in r.checks:
        tc = case(c["name"])
        _properties(tc, {"expected": c.get("expected") or (f"<= {c['limit']:g} {c.get('unit') or ''}".strip()
                                                          if c.get("limit") is not None else ""),
                         "actual": _shown(c), "grade": c.get("grade") or "skip", "optional": c.get("optional", False)})
        if c["verdict"] == SKIP:
            ET.SubElement(tc, "skipped", message=c["message"][:200])
            counts["skipped"] += 1
        elif c["verdict"] == FAIL and not c.get("optional") and not must_fail:
            ET.SubElement(tc, "failure", message=c["message"][:200], type="CriterionFailure").text = c["message"]
            counts["failures"] += 1
        else:
            ET.SubElement(tc, "system-out").text = c["message"]
    if r.verdict != ERROR:
        tc = case("expectation")
        _properties(tc, {"expected": r.expect, "actual": r.run_verdict})
        if r.verdict == FAIL:
            why = [f"expected {r.expect}, the run came to {r.run_verdict}", *(f"problem: {p}" for p in r.problems)]
            ET.SubElement(tc, "failure", message=why[0][:200], type="ExpectationFailure").text = "\n".join(why)
            counts["failures"] += 1
    if r.baseline == "compared":
        tc = case("baseline")
        if r.regressions:
            text = [f"regression: {g['text']}" for g in r.regressions]
            ET.SubElement(tc, "failure", message=text[0][:200], type="Regression").text = "\n".join(text)
            counts["failures"] += 1
    out = ET.SubElement(ts, "system-out")
    out.text = "\n".join([f"log: {r.log_path}", *(f"{k} = {v}" for k, v in sorted(r.metrics.items()))])
    for k, v in counts.items():
        ts.set(k, str(v))


def write_junit(res: SuiteResult) -> Path:
    root = ET.Element("testsuites", name=res.name, time=f"{res.wall_s:.3f}")
    for r in res.results:
        _job_suite(root, res, r)
    for k in ("tests", "failures", "errors", "skipped"):
        root.set(k, str(sum(int(ts.get(k, 0)) for ts in root)))
    p = res.out / "junit.xml"
    ET.ElementTree(root).write(p, encoding="utf-8", xml_declaration=True)
    return p


def write_summary(res: SuiteResult) -> Path:
    doc = {"suite": res.name, "passed": res.passed, "counts": res.counts(), "wall_s": res.wall_s, "jobs": res.jobs,
           "started_at": res.started_at, "baseline": res.baseline_path, "baseline_written": res.baseline_written,
           "interrupted": res.interrupted, "not_run": res.not_run, "cluster": res.cluster, "lost": res.lost,
           "resumed_from": res.resumed_from,
           "scenarios": [asdict(r) for r in res.results]}
    p = res.out / "summary.json"
    p.write_text(json.dumps(doc, indent=2))
    return p


def write_reports(res: SuiteResult) -> None:
    write_summary(res)
    write_junit(res)
    write_html(res)
