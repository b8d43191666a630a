"""Communication faults: a partition of the link, losses in bursts (Gilbert-Elliott), latency spikes, and
duplicated and reordered commands."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from harness.contract import vocabulary as vocab
from harness.contract.scenario import BurstLoss
from harness.log.reader import read_log
from harness.run.runner import run_scenario
from plant_sim.jitter import GilbertElliott

ROOT = Path(__file__).resolve().parent.parent
BASE = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())


def run(tmp_path, name: str, **fields):
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": name, "checks": {}, **fields}))
    return run_scenario(p, out=tmp_path / "runs")


def test_a_partition_loses_exactly_the_states_inside_it(tmp_path):
    r = run(tmp_path, "part", duration_s=1.5, jitter={"partitions": [{"onset_s": 0.5, "duration_s": 0.3}]})
    assert r.outcome == vocab.FINISHED, r.problems
    seqs = set(read_log(r.log_path).states.seq.tolist())
    assert seqs == set(range(150)) - set(range(50, 80))  # 0.5 s <= t < 0.8 s at 100 Hz


def test_a_partition_longer_than_the_watchdog_stops_the_arm_in_realtime(tmp_path):
    r = run(tmp_path, "cut", duration_s=2.0, clock="realtime",
            jitter={"partitions": [{"onset_s": 0.5, "duration_s": 1.0}]})  # the default watchdog: 50 ms
    log = read_log(r.log_path)
    trips = [e for _t, _s, e in log.events if e.kind == vocab.WATCHDOG]
    assert r.outcome == vocab.ABORTED and trips, (r.outcome, [e.kind for _t, _s, e in log.events])
    t0 = log.states.stamp_ns[0]
    assert 0.5 <= (trips[0].stamp_ns - t0) / 1e9 < 0.7


def test_burst_loss_has_the_chains_loss_rate_and_burst_length():
    spec = BurstLoss(p_enter_bad=0.02, p_leave_bad=0.25)
    chain = GilbertElliott(spec, np.random.default_rng(7))
    lost = np.array([chain.lost() for _ in range(200_000)])
    # stationary: bad with p_enter / (p_enter + p_leave), a burst 1 / p_leave messages long
    assert abs(lost.mean() - 0.02 / 0.27) < 0.004
    edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
    bursts = edges[1::2] - edges[::2]
    assert abs(bursts.mean() - 1 / 0.25) < 0.15


def test_a_run_with_burst_loss_logs_bursts_of_missing_states(tmp_path):
    r = run(tmp_path, "burst", duration_s=4.0, jitter={"state_burst_loss": {"p_enter_bad": 0.05, "p_leave_bad": 0.3}})
    assert r.outcome == vocab.FINISHED, r.problems
    seqs = read_log(r.log_path).states.seq
    missing = np.setdiff1d(np.arange(400), seqs)
    runs = np.split(missing, np.flatnonzero(np.diff(missing) != 1) + 1)
    assert len(missing) > 20 and max(len(x) for x in runs) >= 3  # losses come several in a row


def test_latency_spikes_come_with_their_probability_and_leave_the_other_draws_alone():
    from harness.contract.scenario import Jitter
    from plant_sim.jitter import JitterModel

    spiky = JitterModel(Jitter(command_latency={"constant_ms": 1.0, "random_ms": 2.0, "spike_probability": 0.1,
                                                "spike_ms": 20.0}), seed=3)
    calm = JitterModel(Jitter(command_latency={"constant_ms": 1.0, "random_ms": 2.0}), seed=3)
    a = np.array([spiky.command_latency.sample_ns() for _ in range(20_000)]) / 1e6
    b = np.array([calm.command_latency.sample_ns() for _ in range(20_000)]) / 1e6
    spikes = a - b
    assert set(np.round(spikes, 9)) == {0.0, 20.0}  # the same uniform draws, a spike added or not
    assert abs((spikes > 0).mean() - 0.1) < 0.01


def test_duplicated_and_reordered_commands_never_roll_the_arm_back(tmp_path):
    from harness.evaluate.checks import plant_final_status
    from plant_sim.jitter import DUPLICATE_STREAM, REORDER_STREAM

    link = {"command_duplication": {"probability": 0.3, "lag_ms": 3.0},
            "command_reorder": {"probability": 0.2, "delay_ms": 25.0}}
    r = run(tmp_path, "dup", duration_s=2.0, seed=5, jitter=link)
    assert r.outcome == vocab.FINISHED, r.problems
    log = read_log(r.log_path)
    extra = plant_final_status(log).extra
    # the counts are the link's own draws, one per command: the streams recomputed from the seed
    streams = np.random.SeedSequence(5).spawn(REORDER_STREAM + 1)
    n = len(log.commands.seq)
    assert extra["commands_duplicated"] == np.sum(np.random.default_rng(streams[DUPLICATE_STREAM]).random(n) < 0.3)
    assert extra["commands_held_back"] == np.sum(np.random.default_rng(streams[REORDER_STREAM]).random(n) < 0.2)
    # without latency the rest come in order: every copy comes due after the same command took effect, and a
    # held-back one after the next (10 ms later) did, unless that one was held back too
    dup, held = extra["commands_duplicated"], extra["commands_held_back"]
    assert dup < extra["commands_stale"] <= dup + held - plant_final_status(log).commands_pending
    applied = [(st.applied_state_seq, st.applied_command_seq, st.applied_at_ns) for _t, _s, st in log.statuses
               if st.node == vocab.PLANT and st.state == vocab.RUNNING]
    keys = [a[:2] for a in applied]
    assert all(b > a for a, b in zip(keys, keys[1:]))  # each took effect once, none after a newer one
    # and the torque the arm got over each period is the command that report put in force, never an older one
    effort = {seq: e for seq, e in zip(log.commands.seq.tolist(), log.commands.effort)}
    at = np.array([a[2] for a in applied])
    s = log.states
    for k in range(1, len(s.seq)):
        i = np.searchsorted(at, s.stamp_ns[k], side="left") - 1  # in force over the step before the state
        if i >= 0:
            np.testing.assert_allclose(s.effort[k], np.clip(effort[applied[i][1]], -50.0, 50.0), atol=1e-12)
