"""Every rule of harness.evaluate.checks on logs of malformed content: commands of any length (a buggy
controller's, signed, so in the log), empty channels, NaN and infinity anywhere, answers to states that do
not exist, duplicated and missing seqs, final statuses absent or not a record. Each log is written as MCAP,
read back with the reader and judged by ``check_log``: every rule gives a pass, fail or skip with a reason,
none raises (a rule that raises shows as "could not evaluate"), and the metrics are computed.

Example counts: small by default; ``HIL_HYPOTHESIS_PROFILE=deep`` (``make test-deep``) runs many more.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import write_wire_log
from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.scenario import Scenario
from harness.contract.vocabulary import FinalStatus
from harness.evaluate.checks import RULES, check_log
from harness.evaluate.verdict import FAIL, PASS, SKIP
from harness.log.reader import read_log
from harness.model.robots import load_robot

_DEEP = os.environ.get("HIL_HYPOTHESIS_PROFILE") == "deep"
settings.register_profile("hil-logs", max_examples=400 if _DEEP else 40, deadline=None, derandomize=not _DEEP,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
LOGS = settings.get_profile("hil-logs")

ROBOT = load_robot("serial_3r")
NQ = ROBOT.nq
PERIOD = 10_000_000
SCENARIO = Scenario.model_validate({
    "name": "malformed", "robot": "serial_3r", "clock": "lockstep", "duration_s": 0.2, "control_rate_hz": 100,
    "controller": {"kind": "computed_torque"},
    "path": {"kind": "hypotrochoid", "c": 0.02, "period_s": 0.2, "centre": [0.55, 0.0, 0.25]},
    # every limit set, so that every metric rule judges rather than skips
    "checks": {"ee_rmse_max_m": 0.01, "ee_max_err_max_m": 0.02, "joint_rmse_max_rad": 0.1, "latency_p99_max_ms": 5,
               "drops_max": 0},
    "criteria": [{"metric": "ee_error", "success": "<= 5 mm"}, {"metric": "joint_speed", "success": "<= 120 deg/s"},
                 {"metric": "latency", "success": "<= 10 ms"},
                 {"metric": "ee_error", "reduce": "max", "success": "<= 30 mm", "window": {"after": "onset"}}],
    "disturbances": [{"kind": "joint_torque", "torque": 1.0, "onset_s": 0.05}],
}, context={"resolve_controller": False})

numbers = st.one_of(st.floats(-3.0, 3.0), st.sampled_from([math.nan, math.inf, -math.inf, 1e300, 0.0]))


def vectors(n: int):
    return st.lists(numbers, min_size=n, max_size=n).map(np.array)


@st.composite
def commands(draw):
    """(seq, state_seq, effort) of any length, seqs repeated or skipped, states that exist or not."""
    n = draw(st.integers(0, 25))
    out = []
    for i in range(n):
        seq = draw(st.one_of(st.just(i), st.integers(0, 30)))
        state_seq = draw(st.one_of(st.integers(0, 25), st.just(2**32 - 1)))
        length = draw(st.sampled_from([NQ, NQ, 0, 1, NQ - 1, NQ + 1, 7]))
        out.append((seq, state_seq, draw(vectors(length))))
    return out


@st.composite
def malformed_logs(draw) -> list[tuple]:
    items: list[tuple] = [(wire.STATUS, 0, wire.Status(0, vocab.PLANT, vocab.READY))]
    status_seq = 1
    kept = draw(st.sets(st.integers(0, 24), max_size=25))  # which states were logged (none, gaps, all)
    for k in sorted(kept):
        items.append((wire.STATE, k, wire.JointState(k * PERIOD, ROBOT.joint_names, draw(vectors(NQ)),
                                                      draw(vectors(NQ)), draw(vectors(NQ)))))
    for seq, state_seq, effort in draw(commands()):
        items.append((wire.COMMAND, seq, wire.TorqueCommand(state_seq * PERIOD, state_seq, effort)))
        if draw(st.booleans()):  # an applied report, of any latency (negative too)
            at = state_seq * PERIOD + draw(st.integers(-PERIOD, 50 * PERIOD))
            items.append((wire.STATUS, status_seq, wire.Status(abs(at), vocab.PLANT, vocab.RUNNING, seq, state_seq, at)))
            status_seq += 1
    ref_width = draw(st.sampled_from([NQ, NQ, 0, NQ + 1]))  # one width per log: the reader stacks them
    for i, k in enumerate(draw(st.lists(st.integers(0, 26), max_size=25))):
        items.append((wire.REFERENCE, i, wire.Reference(k * PERIOD, k, draw(vectors(ref_width)), draw(vectors(ref_width)),
                                                        draw(vectors(ref_width)), draw(vectors(3)))))
    est_width = draw(st.sampled_from([0, 1, NQ]))
    for i, k in enumerate(draw(st.lists(st.integers(0, 24), max_size=20))):
        items.append((wire.ESTIMATE, i, wire.Estimate(k * PERIOD, k, draw(vectors(est_width)), draw(vectors(2)),
                                                      solve_time_s=draw(numbers), solver_status="ok",
                                                      plan_delay_s=draw(numbers))))
    kinds = st.sampled_from([vocab.DISTURBANCE_ONSET, vocab.WATCHDOG, vocab.CRITERION_FAILED, vocab.COMMAND_REJECTED,
                             vocab.COMMAND_UNAUTHENTICATED, vocab.TORQUE_CLAMPED])
    for i in range(draw(st.integers(0, 4))):
        items.append((wire.EVENT, i, wire.Event(draw(st.integers(0, 30)) * PERIOD, vocab.PLANT, draw(kinds),
                                                draw(st.sampled_from(vocab.SEVERITIES)), draw(st.sampled_from(
                                                    ["", "joint_torque", "state_seq 3: 4 values, robot has 3 joints"])))))
    end = draw(st.sampled_from([None, vocab.FINISHED, vocab.ABORTED]))
    if end is not None:
        counts = FinalStatus(states_dropped=draw(st.integers(0, 30)), commands_rejected=draw(st.integers(0, 30)),
                             commands_pending=draw(st.integers(-1, 5))).to_json()
        detail = draw(st.sampled_from([counts, "robot unreachable", "", "[]"]))
        items.append((wire.STATUS, status_seq, wire.Status(30 * PERIOD, vocab.PLANT, end, detail=detail)))
    return items


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf and 1e300 overflow on the way to a NaN verdict
@settings(LOGS)
@given(items=malformed_logs(), unauthenticated=st.sampled_from([None, 0, 3]), interrupted=st.booleans())
def test_every_rule_judges_a_malformed_log_and_none_raises(items, unauthenticated, interrupted):
    meta: dict[str, dict[str, str]] = {}
    if unauthenticated is not None:
        meta["recorder"] = {"samples_unauthenticated": str(unauthenticated), "unauthenticated_keys": "x=3"}
    if interrupted:
        meta["seal"] = {"outcome": vocab.INTERRUPTED}
    with tempfile.TemporaryDirectory() as tmp:
        log = read_log(write_wire_log(Path(tmp) / "run.mcap", items, metadata=meta, scenario=SCENARIO))
        results = check_log(log, robot=ROBOT)  # the metrics are computed here too
    assert set(RULES) <= {c.name for c in results}
    sent = [e for ch, _s, m, *_ in items if ch == wire.COMMAND for e in [m.effort]]
    assert len(log.commands) == len(sent) and log.commands.lengths.tolist() == [len(e) for e in sent]
    for c in results:
        assert c.verdict in (PASS, FAIL, SKIP), c
        assert c.detail and "could not evaluate" not in c.detail, c.line()
        json.dumps(c.as_dict())
    shape = next(c for c in results if c.name == "command_shape")
    wrong = [e for e in sent if len(e) != NQ or not np.isfinite(e).all()]
    assert shape.verdict == (SKIP if not sent else FAIL if wrong else PASS), shape.line()
    if wrong and len(log.states):  # the states say how many joints; without them the reader can only guess
        assert shape.value == len(wrong), shape.line()
