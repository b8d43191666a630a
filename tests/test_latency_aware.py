"""Latency-aware control: the controller measures the loop's latency from the plant's reports and the
Koopman MPC plans for it (delay_ms: auto, the default)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from controller.blocks.latency import WINDOW, LatencyMeter
from harness.contract import vocabulary as vocab
from harness.contract.scenario import anchor_files
from harness.evaluate.metrics import applied_commands
from harness.log.reader import read_log
from harness.run.runner import run_scenario

ROOT = Path(__file__).resolve().parent.parent


def test_the_meter_plans_for_the_floor_of_recent_latencies_past_a_warm_up():
    m = LatencyMeter()
    first, late = 0.005, [0.046, 0.041, 0.037, 0.034, 0.031, 0.027, 0.023, 0.019, 0.016]  # an FR3 run's start
    steady = [0.002 + 0.0001 * (i % 3) for i in range(WINDOW)]
    seen = []
    for k, lat in enumerate([first, *late, *steady]):
        m.answered(k, 10_000_000 * k)
        m.applied(k, 10_000_000 * k + round(lat * 1e9))
        seen.append(m.estimate_s)
    assert max(seen) <= first + 1e-12  # the warm-up's late answers never raise the plan
    assert abs(m.estimate_s - min(steady)) < 1e-9
    m.applied(10_000, 5)  # a report of a state it never answered: ignored
    assert abs(m.estimate_s - min(steady)) < 1e-9
    for k in range(WINDOW):  # a lasting rise shows once the old floor has left the window
        m.answered(1000 + k, 0)
        m.applied(1000 + k, 6_000_000)
    assert abs(m.estimate_s - 0.006) < 1e-9


def _run(tmp_path: Path, name: str, delay, latency_ms: float, clock: str = "realtime"):
    base = ROOT / "scenarios/default.yaml"
    data = anchor_files(yaml.safe_load(base.read_text()), base.parent)
    data.update(name=name, clock=clock, duration_s=4.0, checks={},
                controller={**data["controller"], "delay_ms": delay},
                jitter={"command_latency": {"constant_ms": latency_ms}})
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return run_scenario(p, out=tmp_path / "runs")


def test_auto_plans_for_the_latency_the_plant_reports_and_keeps_tracking_where_no_compensation_fails(tmp_path):
    auto = _run(tmp_path, "auto", "auto", 5.0)  # half the 100 Hz period, plus the loop's own
    log = read_log(auto.log_path)
    planned = log.estimates.plan_delay_s
    plan = np.median(planned[-100:])
    # the reports those plans were made from: the last 100 steps' and the window before them
    low, typical = np.percentile(applied_commands(log).latency_ns[-(100 + WINDOW):] / 1e9, [1, 50])
    assert planned[0] == 0.0 and plan > 0.005  # nothing until measured, then the latency
    # the meter plans for the floor of the recent reports (controller.blocks.latency): between the low tail of what
    # the plant reported and its median; a comparison with the median alone failed on a loaded machine (plan
    # 6.27 ms, reports p1 / p5 / p50 6.15 / 6.34 / 7.05 ms), and with the whole run's reports when the machine
    # slowed late in the run (plan 6.55 ms, the whole run's p50 6.35 ms)
    assert low - 0.2e-3 <= plan <= typical, (plan, low, typical)
    none = _run(tmp_path, "none", 0.0, 5.0)
    assert auto.outcome == vocab.FINISHED and not [e for _t, _s, e in log.events if e.kind == vocab.WATCHDOG]
    assert auto.metrics["ee_rmse_m"] < 0.005 < none.metrics["ee_rmse_m"], (auto.metrics["ee_rmse_m"],
                                                                          none.metrics["ee_rmse_m"])


def test_a_plan_that_starts_later_tracks_the_reference_as_much_later(tmp_path):
    # lockstep, so the figures repeat: 6 ms of command latency (about the 3R's half period plus the realtime
    # loop's own); planning from the state 6 ms ahead but against the reference of now made the arm trail the
    # path by the latency (2.1x the latency-free RMSE); measured against the reference as much later, 1.4x
    clean = _run(tmp_path, "clean", "auto", 0.0, clock="lockstep")
    late = _run(tmp_path, "late", "auto", 6.0, clock="lockstep")
    assert np.median(read_log(late.log_path).estimates.plan_delay_s[-100:]) == 0.006
    ratio = late.metrics["ee_rmse_m"] / clean.metrics["ee_rmse_m"]
    assert ratio < 1.6, ratio
