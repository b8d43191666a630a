"""A suite's reports: ``index.html`` for people, ``junit.xml`` for CI, ``summary.json`` for tools.

The page is the one a lab reads in the morning, in this order: what needs attention (errors, failures,
regressions, retries, FLAKY scenarios: harness.present.history.flaky), the matrix view (path x disturbance rows, a column per controller, each cell
coloured by ``MATRIX_METRIC`` on one scale per matrix), each scenario's key metrics over the last nights
(``--history``: inline SVG, nights that were not ok in red, a dashed line where the baseline changed) and
its pass rate per night, then every scenario, not-ok ones first (a repeated one with its pass rate, 95 %
interval and each metric's median and range).
"""

from __future__ import annotations

import html
import json
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import asdict
from pathlib import Path

from harness.contract.criteria import FAILURE, SUCCESS
from harness.evaluate.results import JobResult, SuiteResult
from harness.evaluate.verdict import ERROR, FAIL, PASS, SKIP
from harness.present import svg
from harness.present.history import flaky, pass_rates
from harness.present.summary import pass_rate_text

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
    if r.expect == FAILURE:  # failed as it must: not a PASS to the eye (a 190 mm error is no success)
        return "XFAIL", "xfail"
    return "PASS", "pass"


def tonight(res: SuiteResult) -> list[dict]:
    """The nights the report judges flakiness on: the history (tonight last), or tonight alone without one."""
    return res.history or [{"started_at": res.started_at, "scenarios": [asdict(r) for r in res.results]}]


def flaky_reasons(res: SuiteResult) -> dict[str, str]:
    """Scenario id -> why it is FLAKY (harness.present.history.flaky), for those that are."""
    nights = tonight(res)
    return {r.id: why for r in res.results if (why := flaky(nights, r.id))}


def _repeat_note(r: JobResult) -> str:
    """A repeated job's pass rate and interval, what it needed, its seeds and, where checked, the identity."""
    rep = r.repeat
    seeds = rep.get("seeds") or [0]
    text = (f"{pass_rate_text(rep['passes'], rep['runs'], tuple(rep['interval']))}, needs "
            f"{100 * rep['min_pass_rate']:g} %; seeds " + (f"{seeds[0]}..{seeds[-1]}" if rep.get("repeat_seeds") ==
                                                           "derived" else f"{seeds[0]} each"))
    if rep.get("identical") is not None:
        text += "; identical runs" if rep["identical"] else f"; runs DIFFER on {', '.join(rep.get('differing', []))}"
    ranges = [f"{t} {m['median'] * sc:.4g} ({m['min'] * sc:.4g}..{m['max'] * sc:.4g})" for k, t, sc, _f in COLUMNS
              if isinstance(m := rep.get("metrics", {}).get(k), dict)]
    return html.escape(text) + (f"<br><small>median (range): {html.escape(', '.join(ranges))}</small>" if ranges else "")


def _grade(r: JobResult) -> str:
    """The run's own verdict beside the job's: FAILURE, expected."""
    if not r.run_verdict:
        return ""
    return html.escape(r.run_verdict.upper() + ("" if r.expect == SUCCESS else f", expected {r.expect}"))


CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em;margin-bottom:.2em} .sub{color:#555;margin-bottom:1em}
table{border-collapse:collapse;font-size:.9em} th,td{border:1px solid #ccc;padding:4px 8px;vertical-align:top}
th{background:#f2f2f2;text-align:left} td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.pass td.v{background:#d9f2d9;color:#145214;font-weight:600}
tr.fail td.v{background:#f8d7d7;color:#7a1010;font-weight:600}
tr.error td.v{background:#ffe9b3;color:#6b4b00;font-weight:600}
tr.xfail td.v{background:#e6e6f5;color:#33336b;font-weight:600}
ul{margin:0;padding-left:1.1em} pre{margin:0;max-width:38em;white-space:pre-wrap;font-size:.85em}
img{border:1px solid #ddd} .links a{margin-right:.5em} .worse{color:#7a1010}
.retry{background:#ffe9b3;color:#6b4b00;font-size:.8em;padding:0 4px;border-radius:3px}
h2{font-size:1.1em;margin:1.2em 0 .4em} #attention li{margin:.15em 0} #attention .tag{font-weight:600}
table.matrix td.cell{text-align:center;min-width:6em} table.matrix td.cell.bad{outline:2px solid #7a1010}
table.matrix td.cell a{color:#222;text-decoration:none} .legend{font-size:.8em;color:#555}
table.history td{padding:2px 6px} svg.spark{display:block}
.flaky{background:#f5e1ff;color:#5b1a7a;font-size:.8em;padding:0 4px;border-radius:3px}
.rate{font-size:.8em;padding:0 3px} .rate.some{background:#f5e1ff} .rate.none-passed{background:#f8d7d7}
"""


def _row(r: JobResult, out: Path, flaky_why: str = "") -> str:
    label, cls = _verdict(r)
    retry = (f' <span class="retry" title="a worker died while running it; run again on another">RETRIED: '
             f'attempt {r.attempts}</span>' if r.attempts > 1 else "")
    if flaky_why:
        retry += f' <span class="flaky" title="{html.escape(flaky_why)}">FLAKY</span>'
    rate = f" {r.repeat['passes']}/{r.repeat['runs']}" if r.repeat else ""
    where = f" on {html.escape(r.worker)}" if r.worker and r.worker != "local" else ""
    cells = [f'<td data-scenario="{html.escape(r.id)}"><b>{html.escape(r.id)}</b>{retry}<br><small>'
             f"{html.escape(r.outcome or '')} {r.wall_s:.1f} s{where}</small></td>",
             f'<td class="v">{label}{rate}<br><small>{_grade(r)}</small></td>']
    cells += [f'<td class="num">{_metric(r, k, s, f)}</td>' for k, _t, s, f in COLUMNS]
    notes = [f'<li class="repeat">{_repeat_note(r)}</li>'] if r.repeat else []
    if flaky_why:
        notes.append(f'<li class="flaky">FLAKY: {html.escape(flaky_why)}</li>')
    for c in r.failed_checks:
        notes.append(f"<li>check: {html.escape(c['message'])}</li>")
    for g in r.regressions:
        notes.append(f'<li class="worse">worse: {html.escape(g["text"])}</li>')
    for p in r.problems:
        notes.append(f"<li>problem: <pre>{html.escape(p)}</pre></li>")
    if r.error:
        notes.append(f"<li>could not run:<pre>{html.escape(r.error)}</pre></li>")
    if len(notes) == bool(r.repeat) + bool(flaky_why):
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
    return f'<tr class="{cls}" id="row-{html.escape(r.id)}">' + "".join(cells) + "</tr>"


def _rank(r: JobResult) -> int:
    """Errors, failures, regressions and retries first: what a lab looks at before its coffee."""
    if r.verdict == ERROR:
        return 0
    if r.verdict == FAIL:
        return 1
    if r.regressions:
        return 2
    return 3 if r.attempts > 1 else 4


def _why(r: JobResult) -> str:
    if r.verdict == ERROR:
        return (r.error.splitlines() or ["could not run"])[-1]
    reasons = [c["message"] for c in r.failed_checks] + [g["text"] for g in r.regressions] + r.problems[:1]
    return reasons[0] if reasons else f"ran {r.attempts} times"


def _attention(res: SuiteResult, flakes: dict[str, str]) -> str:
    bad = sorted((r for r in res.results if not r.ok or r.attempts > 1 or r.id in flakes), key=_rank)
    if not bad:
        return '<section id="attention"><h2>Needs attention</h2><p>nothing: every scenario passed</p></section>'
    items = []
    for r in bad:
        label, cls = _verdict(r)
        why = _why(r)
        if r.ok and r.attempts > 1:
            label, cls = f"RETRIED ({r.attempts} attempts)", "retried"
        if r.id in flakes:  # a verdict that flips says little, whichever way it went tonight
            label, cls, why = f"FLAKY ({label})", cls + " flaky", flakes[r.id]
        items.append(f'<li class="{cls}" data-scenario="{html.escape(r.id)}"><span class="tag">{label}</span> '
                     f"<b>{html.escape(r.id)}</b>: {html.escape(why[:240])}</li>")
    return (f'<section id="attention"><h2>Needs attention ({len(bad)})</h2><ul>{"".join(items)}</ul>'
            "</section>")


MATRIX_METRIC = ("ee_rmse_m", "EE RMSE", 1e3, "mm")  # key, title, scale, unit: what the matrix cells show


def _heat(t: float) -> str:
    """Green (best of the matrix) through yellow to red (worst)."""
    return f"hsl({120.0 * (1.0 - max(0.0, min(1.0, t))):.0f}, 70%, 78%)"


def _finite(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def _matrices(res: SuiteResult) -> str:
    key, title, scale, unit = MATRIX_METRIC
    groups: dict[str, list[JobResult]] = {}
    for r in res.results:
        if r.axes:
            groups.setdefault(r.axes.get("base", ""), []).append(r)
    parts = []
    for base, rs in groups.items():
        def labels(axis: str) -> list[str]:
            return list(dict.fromkeys(r.axes.get(axis, "-") for r in rs))

        paths, dists, ctrls = labels("path"), labels("disturbance"), labels("controller")
        vals = [v for r in rs if (v := _finite(r.metrics.get(key))) is not None and v > 0]
        lo, hi = (min(vals), max(vals)) if vals else (1.0, 1.0)
        span = math.log(hi / lo) if hi > lo else 0.0  # log: errors span decades between controllers

        cell = {(r.axes.get("path", "-"), r.axes.get("disturbance", "-"), r.axes.get("controller", "-")): r for r in rs}
        rows = []
        for p_ in paths:
            for d in dists:
                tds = [f"<th>{html.escape(p_)} / {html.escape(d)}</th>"]
                for c in ctrls:
                    r = cell.get((p_, d, c))
                    if r is None:
                        tds.append("<td>&ndash;</td>")
                        continue
                    v = _finite(r.metrics.get(key))
                    t = (math.log(v / lo) / span if span else 0.0) if v and v > 0 else 1.0
                    label, _cls = _verdict(r)
                    shown = f"{v * scale:.3g} {unit}" if v is not None else "no data"
                    tds.append(f'<td class="cell{"" if r.ok else " bad"}" style="background:{_heat(t)}" '
                               f'data-scenario="{html.escape(r.id)}" data-value="{v if v is not None else ""}" '
                               f'title="{html.escape(r.id)}"><a href="#row-{html.escape(r.id)}">{shown}<br>'
                               f"<small>{label}</small></a></td>")
                rows.append("<tr>" + "".join(tds) + "</tr>")
        head = "<tr><th>path / disturbance</th>" + "".join(f"<th>{html.escape(c)}</th>" for c in ctrls) + "</tr>"
        legend = (f'<div class="legend">colour: {title} on a log scale, green {lo * scale:.3g} {unit} to red '
                  f"{hi * scale:.3g} {unit}; an outlined cell is not ok</div>" if vals else "")
        parts.append(f'<h2>matrix {html.escape(base)}: {title} ({unit})</h2><table class="matrix" '
                     f'data-base="{html.escape(base)}">{head}{"".join(rows)}</table>{legend}')
    return f'<section id="matrix">{"".join(parts)}</section>' if parts else ""


HISTORY_METRICS = [("ee_rmse_m", "EE RMSE", 1e3, "mm"), ("ee_max_err_m", "EE max", 1e3, "mm")]
SPARK_W, SPARK_H, PAD = 240, 54, 6


def _night_ok(s: dict) -> bool:
    return s.get("verdict") == PASS and not s.get("regressions")


def _spark(nights: list[dict], sid: str, key: str, scale: float, unit: str) -> str:
    """One metric of one scenario over the nights: a polyline, the not-ok nights in red, a dashed line
    where the baseline changed; every point has its value as a tooltip."""
    pts = []
    for i, n in enumerate(nights):
        s = next((x for x in n.get("scenarios", []) if x.get("id") == sid), None)
        v = _finite((s or {}).get("metrics", {}).get(key))
        if s is not None and v is not None:
            pts.append((i, v * scale, _night_ok(s), str(n.get("started_at", ""))))
    if not pts:
        return "<td>&ndash;</td>"
    lo, hi = min(p[1] for p in pts), max(p[1] for p in pts)
    box = svg.Panel(PAD, PAD, SPARK_W - 2 * PAD, SPARK_H - 2 * PAD, (0.0, float(max(1, len(nights) - 1))),
                    (lo, hi) if hi > lo else (lo - 1.0, lo + 1.0))  # a flat history sits in the middle

    def x(i: float) -> float:
        return float(box.px(i))

    def y(v: float) -> float:
        return float(box.py(v))

    marks = []
    for i in range(1, len(nights)):
        if nights[i].get("baseline_digest") != nights[i - 1].get("baseline_digest"):
            xi = x(i - 0.5)
            marks.append(f'<line class="baseline-change" x1="{xi:.1f}" x2="{xi:.1f}" y1="0" y2="{SPARK_H}" '
                         f'stroke="#555" stroke-dasharray="3,2"><title>baseline changed before '
                         f'{html.escape(str(nights[i].get("started_at", "")))}</title></line>')
    line = svg.points(box, [p[0] for p in pts], [p[1] for p in pts])
    dots = "".join(f'<circle class="night{"" if ok else " bad"}" cx="{x(i):.1f}" cy="{y(v):.1f}" r="{2.5 if ok else 3.5}" '
                   f'fill="{"#2b6cb0" if ok else "#c53030"}"><title>{html.escape(t)}: {v:.4g} {unit}'
                   f'{"" if ok else " (not ok)"}</title></circle>' for i, v, ok, t in pts)
    return (f'<td><svg class="spark" data-metric="{key}" data-points="{len(pts)}" width="{SPARK_W}" '
            f'height="{SPARK_H}" viewBox="0 0 {SPARK_W} {SPARK_H}" role="img">{"".join(marks)}'
            f'<polyline points="{line}" fill="none" stroke="#2b6cb0" stroke-width="1.5"/>{dots}</svg>'
            f"<small>{pts[-1][1]:.4g} {unit} (range {lo:.4g}..{hi:.4g})</small></td>")


def _rates(nights: list[dict], sid: str) -> str:
    """Each night's runs that passed, k/n, oldest first: a repeated scenario's rate, or 1/1 and 0/1."""
    cells = []
    for night in pass_rates(nights, sid):
        if night is None:
            cells.append('<span class="rate none">&ndash;</span>')
            continue
        when, k, n = night
        cls = "all" if k == n else "none-passed" if k == 0 else "some"
        cells.append(f'<span class="rate {cls}" data-passes="{k}" data-runs="{n}" title="{html.escape(when)}">'
                     f"{k}/{n}</span>")
    return f'<td class="rates">{" ".join(cells)}</td>'


def _history(res: SuiteResult) -> str:
    nights = res.history
    if not nights:
        return ""
    changes = sum(nights[i].get("baseline_digest") != nights[i - 1].get("baseline_digest") for i in range(1, len(nights)))
    head = ("<tr><th>scenario</th>" + "".join(f"<th>{t} ({u})</th>" for _k, t, _s, u in HISTORY_METRICS)
            + "<th>passed per night</th></tr>")
    rows = [f'<tr data-scenario="{html.escape(r.id)}"><td>{html.escape(r.id)}</td>'
            + "".join(_spark(nights, r.id, k, sc, u) for k, _t, sc, u in HISTORY_METRICS) + _rates(nights, r.id)
            + "</tr>" for r in sorted(res.results, key=_rank)]
    return (f'<section id="history"><h2>the last {len(nights)} night(s)</h2><div class="legend">oldest left, '
            f"tonight right; red: not ok that night; dashed: the baseline changed ({changes} time(s))</div>"
            f'<table class="history">{head}{"".join(rows)}</table></section>')


def write_html(res: SuiteResult) -> Path:
    c = res.counts()
    head = "".join(f"<th>{t}</th>" for t in ["scenario", "verdict", *(t for _k, t, _s, _f in COLUMNS),
                                               "failed checks / regressions", "plot", "files"])
    base = f"baseline {html.escape(res.baseline_path)}" if res.baseline_path else "no baseline"
    if res.baseline_written:
        base += " (rewritten by this run)"
    verdict = "INTERRUPTED" if res.interrupted else "PASSED" if res.passed else "FAILED"
    flakes = flaky_reasons(res)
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
<div class="sub">{c['passed']}/{c['total']} passed, {c['failed']} failed checks, {c['regressed']} regressed, {c['errors']} could not run, {len(flakes)} flaky;
{res.wall_s:.0f} s wall time with {res.jobs} worker(s); started {html.escape(res.started_at)}; {base}</div>
{_attention(res, flakes)}
{_matrices(res)}
{_history(res)}
<h2>every scenario</h2>
<table id="scenarios"><tr>{head}</tr>
{''.join(_row(r, res.out, flakes.get(r.id, "")) for r in sorted(res.results, key=_rank))}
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
                     "scenario": r.scenario_path, "attempts": r.attempts, "worker": r.worker,
                     **({"pass_rate": f"{r.repeat['passes']}/{r.repeat['runs']}"} if r.repeat else {})})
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
    must_fail = r.expect == FAILURE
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
           "resumed_from": res.resumed_from, "baseline_digest": res.baseline_digest, "flaky": flaky_reasons(res),
           "scenarios": [asdict(r) for r in res.results]}
    p = res.out / "summary.json"
    p.write_text(json.dumps(doc, indent=2))
    return p


def write_reports(res: SuiteResult) -> None:
    write_summary(res)
    write_junit(res)
    write_html(res)
