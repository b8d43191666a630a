"""The morning report in a real browser: headless Chromium (Debian's ``chromium``; ``make test`` installs it)
renders index.html of real suite runs, takes a screenshot and dumps the DOM it built.

Three nights of a small real matrix (one of them fails a check, the baseline is rewritten between the
second and third), kept with ``--history``: the page must put the failure first, colour the matrix by the
metric, and plot each scenario over the nights with the baseline change marked.
"""

from __future__ import annotations

import shutil
import struct
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest
import yaml

from harness.run.executor import run_suite

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed (Debian: apt-get install "
                                "chromium; make test installs it)")


def _browser(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                           "--window-size=1400,1800", *args], capture_output=True, text=True, timeout=120)


class _Dom(HTMLParser):
    """The rendered DOM's elements as (tag, attributes, text inside, up to the next element)."""

    def __init__(self) -> None:
        super().__init__()
        self.elements: list[tuple[str, dict[str, str], list[str]]] = []

    def handle_starttag(self, tag: str, attrs) -> None:
        self.elements.append((tag, {k: v or "" for k, v in attrs}, []))

    def handle_data(self, data: str) -> None:
        if self.elements:
            self.elements[-1][2].append(data)

    def find(self, tag: str, **attrs: str) -> list[dict[str, str]]:
        return [a for t, a, _x in self.elements if t == tag and all(a.get(k.replace("_", "-")) == v or
                                                                     (v == "*" and k.replace("_", "-") in a)
                                                                     for k, v in attrs.items())]


def test_the_report_in_a_real_browser(tmp_path):
    base = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    (tmp_path / "base.yaml").write_text(yaml.safe_dump({**base, "name": "b", "duration_s": 1.0}))
    suite = tmp_path / "morning.suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "morning", "scenarios": [{"matrix": {
        "base": "base.yaml",
        "paths": {"hypo": {"kind": "hypotrochoid", "c": 0.05, "period_s": 10, "centre": [0.55, 0, 0.25], "plane": "xy"}},
        "disturbances": {"d0": [], "d1": [{"kind": "actuator_fault", "gain": -0.6, "onset_s": 0.3}]},
        "controllers": {"ct": {"kind": "computed_torque", "kp": 400, "kd": 40}}}}]}, sort_keys=False))
    nights, baseline = tmp_path / "nights", tmp_path / "baseline.json"
    run_suite(suite, jobs=2, out=tmp_path / "n1", baseline=baseline, update_baseline=True, history=nights)
    run_suite(suite, jobs=2, out=tmp_path / "n2", baseline=baseline, history=nights)
    baseline.write_text(baseline.read_text().replace('"suite"', '"note": "rewritten", "suite"', 1))  # a new baseline
    res = run_suite(suite, jobs=2, out=tmp_path / "n3", baseline=baseline, history=nights)
    assert len(list(nights.glob("morning-*.json"))) == 3
    failing = "b-hypo-d1-ct"  # the actuator fault drives computed torque off its 5 mm limit
    assert {r.id for r in res.results if not r.ok} == {failing}

    page = tmp_path / "n3" / "index.html"
    shot = tmp_path / "shot.png"
    r = _browser(f"--screenshot={shot}", page.as_uri())
    assert shot.is_file(), r.stderr
    png = shot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", png[16:24]) == (1400, 1800)
    assert len(png) > 20_000  # a rendered page, not a blank one

    dump = _browser("--dump-dom", page.as_uri())
    assert dump.returncode == 0 and "<html" in dump.stdout, dump.stderr
    dom = _Dom()
    dom.feed(dump.stdout)
    text = " ".join(" ".join(x) for _t, _a, x in dom.elements)
    assert "suite morning: FAILED" in text

    # failures first: the attention list, and the first row of the full table
    attention = dom.find("li", data_scenario="*")
    assert [a["data-scenario"] for a in attention] == [failing]
    rows = [a["id"] for a in dom.find("tr", id="*")]
    assert rows[0] == f"row-{failing}" and len(rows) == 2

    # the matrix: a cell per variant, coloured by the metric (the worse one redder), the failing one outlined
    cells = {a["data-scenario"]: a for a in dom.find("td", data_value="*")}
    assert set(cells) == {"b-hypo-d0-ct", failing}
    hue = {k: int(a["style"].split("hsl(")[1].split(",")[0]) for k, a in cells.items()}
    assert hue["b-hypo-d0-ct"] == 120 and hue[failing] == 0
    assert "bad" in cells[failing]["class"] and "bad" not in cells["b-hypo-d0-ct"]["class"]
    assert float(cells[failing]["data-value"]) == pytest.approx(
        next(x.metrics["ee_rmse_m"] for x in res.results if x.id == failing))

    # history: every scenario plotted over the kept nights, and the baseline change marked once
    sparks = dom.find("svg", data_metric="ee_rmse_m")
    assert len(sparks) == 2 and {s["data-points"] for s in sparks} == {str(len(res.history))}
    assert len(res.history) == 3
    # the baseline changed once (before the third night): one dashed mark in each plot
    assert len(dom.find("line", **{"class": "baseline-change"})) == len(dom.find("svg", data_metric="*")) == 4
