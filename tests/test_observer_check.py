"""The observer-settling rule on logs that carry estimates (written here with the wire codec and mcap)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import write_wire_log
from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.scenario import parse_scenario
from harness.evaluate.checks import Rules, check_log
from harness.log.reader import read_log

ROOT = Path(__file__).resolve().parent.parent
NS = "hil/obs"


def _write(path: Path, tau_s: float, onset_s: float = 0.5, n: int = 300, rate: float = 100.0, kind: str = "joint_torque",
           shape=None) -> None:
    sc = parse_scenario((ROOT / "scenarios/computed_torque.yaml").read_text(), overrides={"duration_s": n / rate})
    items = []
    q = np.array([0.0, -1.2, 1.8])
    z = np.zeros(3)
    for k in range(n):
        t_ns = int(k * 1e9 / rate)
        tt = k / rate
        d = 0.0 if tt < onset_s else (8.0 * (1.0 - np.exp(-(tt - onset_s) / tau_s)) if shape is None else shape(tt - onset_s))
        msgs = [(wire.STATE, wire.JointState(t_ns, ("j1", "j2", "j3"), q, z, z)),
                (wire.COMMAND, wire.TorqueCommand(t_ns, k, z)),
                (wire.REFERENCE, wire.Reference(t_ns, k, q, z, z, np.zeros(3))),
                (wire.ESTIMATE, wire.Estimate(t_ns, k, np.array([d, 0.0, 0.0]), np.zeros(6))),
                (wire.STATUS, wire.Status(t_ns, "plant", vocab.RUNNING, k, k, t_ns))]
        if k == int(onset_s * rate):
            msgs.append((wire.EVENT, wire.Event(t_ns, "plant", "disturbance_onset", "info", kind)))
        items += [(ch, k, m, t_ns + 1) for ch, m in msgs]
    end = wire.Status(n * int(1e9 / rate), "plant", vocab.FINISHED, detail=json.dumps({"states_dropped": 0}))
    items.append((wire.STATUS, n, end, n * int(1e9 / rate) + 1))
    write_wire_log(path, items, NS, scenario=sc)


def test_observer_settling_passes_for_a_fast_estimate_and_names_the_onset_for_a_slow_one(tmp_path):
    fast, slow = tmp_path / "fast.mcap", tmp_path / "slow.mcap"
    _write(fast, tau_s=0.1)  # within 10 % after 0.23 s
    _write(slow, tau_s=0.6)  # within 10 % after 1.38 s
    r_fast = {c.name: c for c in check_log(read_log(fast), Rules(settle_time_s=1.0))}
    assert r_fast["observer_settling"].verdict == "pass", r_fast["observer_settling"].line()
    fast_s = r_fast["observer_settling"]
    assert fast_s.value == pytest.approx(0.1 * np.log(10), abs=0.02) and fast_s.limit == 1.0 and fast_s.unit == "s"
    r_slow = {c.name: c for c in check_log(read_log(slow), Rules(settle_time_s=1.0))}
    s = r_slow["observer_settling"]
    assert s.verdict == "fail" and 1.2 <= s.value < 1.3, s.line()  # band around the final 7.85
    assert s.at_s == pytest.approx(0.5 + 1.0) and "onset 1" in s.where
    assert {c.name: c for c in check_log(read_log(slow), Rules(settle_time_s=1.5))}["observer_settling"].verdict == "pass"
    assert r_slow["sequence"].verdict == "pass" and r_slow["latency"].verdict == "pass"


def test_a_varying_disturbance_is_judged_against_its_moving_average(tmp_path):
    # an end-effector force maps through J(q)^T: its lumped torque drifts along the path
    smooth = lambda s: 4.0 + 2.0 * np.sin(2 * np.pi * 0.3 * s)  # noqa: E731
    ringing = lambda s: smooth(s) + 3.0 * np.exp(-s / 0.8) * np.sin(2 * np.pi * 6 * s)  # noqa: E731
    ok, bad = tmp_path / "smooth.mcap", tmp_path / "ringing.mcap"
    _write(ok, 0, kind="ee_force", shape=smooth)
    _write(bad, 0, kind="ee_force", shape=ringing)
    r_ok = {c.name: c for c in check_log(read_log(ok))}["observer_settling"]
    r_bad = {c.name: c for c in check_log(read_log(bad))}["observer_settling"]
    assert r_ok.verdict == "pass", r_ok.line()
    assert r_bad.verdict == "fail" and r_bad.value > r_bad.limit and "(ee_force)" in r_bad.where, r_bad.line()
    assert r_ok.value < 0.5 < r_bad.value  # settled onto the moving average at once vs. ringing for seconds
    # as a constant disturbance the drift itself would count as not settled
    _write(tmp_path / "drift.mcap", 0, kind="joint_torque", shape=smooth)
    assert {c.name: c for c in check_log(read_log(tmp_path / "drift.mcap"))}["observer_settling"].verdict == "fail"


def test_a_move_in_the_last_half_window_is_not_judged_against_a_one_sided_average(tmp_path):
    """An estimate that moves in the last window_s / 2 (0.25 s) of the run, where no centred average fits,
    is still settled; the same move a second earlier, judged against whole averages, is not."""
    smooth = lambda s: 4.0 + 2.0 * np.sin(2 * np.pi * 0.3 * s)  # noqa: E731
    for name, kick_at, verdict in (("end", 2.27, "pass"), ("earlier", 1.27, "fail")):
        # estimates run from the onset at 0.5 s to 2.99 s; the kick lasts 0.2 s from kick_at after the onset
        _write(tmp_path / f"{name}.mcap", 0, kind="ee_force",
               shape=lambda s, a=kick_at: smooth(s) + (3.0 if a <= s < a + 0.2 else 0.0))
        r = {c.name: c for c in check_log(read_log(tmp_path / f"{name}.mcap"))}["observer_settling"]
        assert r.verdict == verdict, (name, r.line())
