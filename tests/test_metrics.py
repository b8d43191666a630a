"""Metrics and checks on crafted logs whose right answers are known, and the run plot."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from conftest import write_wire_log
from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.scenario import Scenario
from harness.evaluate.checks import check_log
from harness.evaluate.metrics import compute_metrics
from harness.log.reader import read_log
from harness.model.dynamics import ee_position, pin_robot
from harness.model.robots import load_robot

NS = "hil/arm"
PERIOD = 10_000_000
N = 100
OFFSET = np.array([0.006, 0.0, 0.008])  # |OFFSET| = 1 cm
JOINT_OFFSET = 0.02  # rad, on joint 1 only
MISSING_STATE = 50  # never published: a state drop
UNANSWERED = 10  # published, never answered
DROPPED_CMD = 20  # sent, never applied


def write_log(path: Path, items: list[tuple[str, int, wire.Message]]) -> None:
    write_wire_log(path, items, NS, {"run": {"scenario": "crafted", "robot": "serial_3r"}})


def crafted(robot, pr) -> tuple[list, list[float]]:
    items: list = [(wire.STATUS, 0, wire.Status(0, "plant", vocab.READY))]
    latencies = []
    cmd_seq = 0
    status_seq = 1
    t_grid = np.arange(N) * PERIOD
    for k in range(N):
        t = int(t_grid[k])
        q = robot.q_home + 0.3 * np.sin(2 * np.pi * k / N + np.arange(robot.nq))
        if k == MISSING_STATE:
            continue
        effort = np.full(robot.nq, 1.0 + k / 10)
        items.append((wire.STATE, k, wire.JointState(t, robot.joint_names, q, np.zeros(robot.nq), effort)))
        if k == UNANSWERED:
            continue
        q_ref = q.copy()
        q_ref[0] += JOINT_OFFSET
        ee_ref = ee_position(pr, q) + OFFSET  # the actual EE misses the desired one by exactly 1 cm
        items.append((wire.REFERENCE, cmd_seq, wire.Reference(t, k, q_ref, np.zeros(robot.nq), np.zeros(robot.nq), ee_ref)))
        items.append((wire.COMMAND, cmd_seq, wire.TorqueCommand(t, k, effort)))
        last = k == N - 1
        if cmd_seq != DROPPED_CMD and not last:  # the last command is still in flight when the run ends
            lat = (1 + cmd_seq % 5) * 1_000_000
            latencies.append(lat / 1e6)
            items.append((wire.STATUS, status_seq, wire.Status(t + lat, "plant", vocab.RUNNING, cmd_seq, k, t + lat)))
            status_seq += 1
        cmd_seq += 1
    items.append((wire.EVENT, 0, wire.Event(5 * PERIOD, "plant", "torque_clamped", "warn", "joint 1")))
    items.append((wire.EVENT, 1, wire.Event(30 * PERIOD, "plant", "disturbance_onset", "info", "joint_torque")))
    items.append((wire.EVENT, 2, wire.Event(60 * PERIOD, "plant", "torque_clamped", "warn", "joint 2")))
    items.append((wire.EVENT, 3, wire.Event(90 * PERIOD, "plant", "watchdog", "error", "no fresh command")))
    items.append((wire.STATUS, status_seq, wire.Status(N * PERIOD, "plant", vocab.ABORTED)))
    return items, latencies


@pytest.fixture(scope="module")
def robot():
    return load_robot("serial_3r")


@pytest.fixture(scope="module")
def log_and_latencies(robot, tmp_path_factory):
    pr = pin_robot(robot)
    items, lat = crafted(robot, pr)
    path = tmp_path_factory.mktemp("metrics") / "crafted.mcap"
    write_log(path, items)
    return read_log(path), lat


def test_metrics_of_a_crafted_log(robot, log_and_latencies) -> None:
    log, lat = log_and_latencies
    m = compute_metrics(log, robot)
    assert m["states"] == N - 1
    assert m["unanswered_states"] == 1 and m["paired_states"] == N - 2
    assert m["ee_rmse_m"] == pytest.approx(0.01, abs=1e-9)
    assert m["ee_max_err_m"] == pytest.approx(0.01, abs=1e-9)
    assert m["joint_rmse_rad"] == pytest.approx(JOINT_OFFSET / math.sqrt(robot.nq), rel=1e-9)
    assert m["latency_p50_ms"] == pytest.approx(np.percentile(lat, 50))
    assert m["latency_p99_ms"] == pytest.approx(np.percentile(lat, 99))
    assert m["latency_max_ms"] == pytest.approx(5.0)
    assert m["commands"] == N - 2 and m["commands_applied"] == N - 4
    assert m["state_drops"] == 1
    assert m["command_drops"] == 1 and m["commands_in_flight_at_end"] == 1
    assert m["drops"] == 2
    assert m["events_warn"] == 2 and m["events_error"] == 1
    assert m["max_abs_torque_nm"] == pytest.approx(1.0 + (N - 1) / 10)
    assert m["duration_s"] == pytest.approx((N - 1) * PERIOD / 1e9)
    assert all(isinstance(v, (int, float)) for v in m.values())


def _limits(log, robot, metrics=None, criteria=(), **checks) -> dict:
    """The log judged as a scenario with these ``checks:`` (and criteria) would judge it, by check name."""
    sc = Scenario.model_validate({
        "name": "crafted", "robot": "serial_3r", "clock": "lockstep", "duration_s": 1.0, "control_rate_hz": 100,
        "controller": {"kind": "computed_torque"}, "checks": checks, "criteria": list(criteria),
        "path": {"kind": "hypotrochoid", "c": 0.02, "period_s": 1.0, "centre": [0.55, 0.0, 0.25]},
    }, context={"resolve_controller": False})
    return {r.name: r for r in check_log(log, scenario=sc, robot=robot, metrics=metrics)}


def test_the_scenario_limits_are_judged_on_the_log(robot, log_and_latencies) -> None:
    log, _ = log_and_latencies
    m = compute_metrics(log, robot)
    results = _limits(log, robot, ee_rmse_max_m=0.02, latency_p99_max_ms=4.0, drops_max=1)
    assert {"ee_rmse", "ee_max_err", "joint_rmse", "latency_p99", "drops", "error_events"} <= set(results)
    assert results["ee_max_err"].verdict == results["joint_rmse"].verdict == "skip"  # no limit set
    ee = results["ee_rmse"]
    assert ee.verdict == "pass" and ee.value == pytest.approx(0.01, abs=1e-9) and ee.detail.endswith("m <= 0.02 m")
    p99 = results["latency_p99"]
    assert p99.verdict == "fail" and p99.value == pytest.approx(m["latency_p99_ms"]) and p99.limit == 4.0 and p99.unit == "ms"
    assert results["drops"].verdict == "fail" and results["drops"].value == 2 and results["drops"].limit == 1
    errors = results["error_events"]
    assert errors.verdict == "fail" and errors.value == 1 and isinstance(errors.value, int)
    assert errors.where == "plant/watchdog" and errors.detail == "1 error event(s); first plant/watchdog (no fresh command)"
    # allowing error events skips that rule; a max over the limit fails with the metric's value
    allowed = _limits(log, robot, allow_error_events=True, ee_max_err_max_m=0.005)
    assert allowed["ee_max_err"].verdict == "fail" and allowed["ee_max_err"].value == pytest.approx(0.01, abs=1e-9)
    assert allowed["ee_max_err"].detail.startswith("ee_max_err_m = 0.01 m > limit 0.005 m")
    assert allowed["error_events"].verdict == "skip"
    nodata = _limits(log, robot, metrics={**m, "latency_p99_ms": math.nan}, latency_p99_max_ms=10.0)
    assert nodata["latency_p99"].verdict == "fail" and nodata["latency_p99"].value is None
    tight = _limits(log, robot, ee_rmse_max_m=0.005)["ee_rmse"]  # 1 cm from the first state: over it from there
    assert tight.verdict == "fail" and tight.at_s == 0.0 and tight.where == "state seq 0"


def test_a_limit_of_checks_is_the_criterion_it_reads_as(robot, log_and_latencies) -> None:
    """checks.ee_rmse_max_m, ee_max_err_max_m and the error-event rule judge as the criteria that say the same."""
    log, _ = log_and_latencies
    same = [{"name": "rms", "metric": "ee_error", "reduce": "rms", "success": 0.0099},
            {"name": "max", "metric": "ee_error", "reduce": "max", "success": 0.02},
            {"name": "errors", "metric": "error_events", "success": 0}]
    r = _limits(log, robot, criteria=same, ee_rmse_max_m=0.0099, ee_max_err_max_m=0.02)
    for check, crit in (("ee_rmse", "rms"), ("ee_max_err", "max"), ("error_events", "errors")):
        assert (r[check].verdict, r[check].value) == (r[crit].verdict, r[crit].value), (r[check], r[crit])
    assert [r[n].verdict for n in ("ee_rmse", "ee_max_err", "error_events")] == ["fail", "pass", "fail"]


SVG = "{http://www.w3.org/2000/svg}"


def _panel(root, cls: str):
    return next(g for g in root.iter(f"{SVG}g") if cls in g.get("class", "").split())


def _y_scale(root, cls: str):
    """Pixel -> value of a panel's y axis, fitted through its tick labels."""
    ticks = [(float(t.get("y")) - 4, float(t.text.replace("\u2212", "-"))) for t in _panel(root, cls).iter(f"{SVG}text")
             if t.get("class") == "ytick"]
    assert len(ticks) >= 3
    py, v = np.array(ticks).T
    slope, icpt = np.polyfit(py, v, 1)
    assert np.allclose(slope * py + icpt, v, atol=0.06 * abs(slope))  # evenly spaced and labelled right (to 0.1 px)
    return lambda p: slope * np.asarray(p) + icpt


def _polyline_y(root, cls: str) -> np.ndarray:
    lines = [e for e in root.iter(f"{SVG}polyline") if cls in e.get("class", "").split()]
    return np.array([[float(c) for c in pt.split(",")] for e in lines for pt in e.get("points").split()])[:, 1]


def test_plot(robot, log_and_latencies, tmp_path: Path) -> None:
    import xml.etree.ElementTree as ET

    from harness.present.plot import plot_run

    log, _ = log_and_latencies
    out = plot_run(log, robot, tmp_path / "run.svg")
    root = ET.parse(out).getroot()
    assert root.tag == f"{SVG}svg"
    titles = {g.get("data-title") for g in root.iter(f"{SVG}g") if "panel" in g.get("class", "").split()}
    assert titles == {"end-effector path", "end-effector error", "applied joint torques"}
    # the error is 10 mm on every paired state: the drawn line reads 10 mm off the panel's own ticks
    err_mm = _y_scale(root, "error")(_polyline_y(root, "ee-error"))
    assert len(err_mm) == len(log.states) - 1 and np.allclose(err_mm, 10.0, atol=0.05)
    # torques: the highest drawn point reads as the log's largest effort, within a pixel's worth
    to_nm = _y_scale(root, "torque")
    drawn = to_nm(_polyline_y(root, "torque"))
    per_px = abs(to_nm(0) - to_nm(1))
    assert abs(drawn.max() - log.states.effort.max()) <= per_px and abs(drawn.min() - log.states.effort.min()) <= per_px
    # one disturbance onset (both time panels) and one error event, drawn where they happened
    classes = [e.get("class") for e in root.iter(f"{SVG}line")]
    assert classes.count("onset") == 2 and classes.count("error-event") == 1 and classes.count("rmse") == 1
    assert not list(tmp_path.glob("*.part"))


def test_decimated_series_keep_every_columns_extremes_in_order() -> None:
    from harness.present.svg import decimate

    rng = np.random.default_rng(3)
    n, columns = 100_003, 640
    x = np.arange(n) * 1e-3
    y = np.cumsum(rng.normal(size=n))
    y[[7, 50_000, n - 2]] = [1e3, -1e3, 2e3]  # spikes a line drawn from every 10th point would miss
    y[1234] = np.nan  # a gap is not a peak
    xd, yd = decimate(x, y, columns)
    assert len(xd) <= 4 * (columns + 1) and np.all(np.diff(xd) > 0)
    assert xd[0] == x[0] and xd[-1] == x[-1]
    assert {1e3, -1e3, 2e3} <= set(yd.tolist())
    b = -(-n // columns)
    for lo in range(0, n, b):  # each pixel column's lowest and highest sample is kept
        seg = y[lo:lo + b]
        assert np.nanmin(seg) in yd[(xd >= x[lo]) & (xd <= x[min(lo + b, n) - 1])]
        assert np.nanmax(seg) in yd[(xd >= x[lo]) & (xd <= x[min(lo + b, n) - 1])]
    short = np.arange(100.0)
    assert decimate(short, short, columns)[0] is short  # short series pass unchanged


def test_ticks_are_round_and_labelled_with_the_decimals_their_step_needs() -> None:
    from harness.present.svg import nice_ticks, tick_label

    for (lo, hi), labels in {(0.0, 12.5): ["0.0", "2.5", "5.0", "7.5", "10.0", "12.5"],
                             (0.4, 0.7): ["0.40", "0.45", "0.50", "0.55", "0.60", "0.65", "0.70"],
                             (-2.4, 1.5): ["\u22122", "\u22121", "0", "1"]}.items():
        ticks = nice_ticks(lo, hi, 6)
        assert [tick_label(v, ticks[1] - ticks[0]) for v in ticks] == labels


def test_a_long_path_is_drawn_in_half_pixel_steps_with_its_ends() -> None:
    from harness.present.svg import Panel, points

    p = Panel(0, 0, 400, 400, (-1.1, 1.1), (-1.1, 1.1))
    t = np.linspace(0.0, 2 * np.pi * 0.999, 60_000)
    xy = np.array([[float(c) for c in pt.split(",")] for pt in points(p, np.cos(t), np.sin(t)).split()])
    circumference = 2 * np.pi * 400 / 2.2
    assert 2 * circumference <= len(xy) <= 4 * circumference  # a few per pixel, not 60 000
    assert np.allclose(xy[0], [p.px(1.0), p.py(0.0)], atol=0.05)
    assert np.allclose(xy[-1], [p.px(np.cos(t[-1])), p.py(np.sin(t[-1]))], atol=0.05)
    assert np.all(np.hypot(*np.diff(xy, axis=0).T) < 1.5)  # no visible corner cut
