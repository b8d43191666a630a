"""Scoring a run from its log alone (the scenario's limits on these are rules in harness.evaluate.checks).

Definitions (keys carry their units):

- ``ee_rmse_m`` / ``ee_max_err_m``: per state, ``|FK(q) - ee_ref|`` where
  ``ee_ref`` is the ``Reference.ee_position`` whose ``state_seq`` is that
  state's seq (the desired position at that state's instant); RMS and max over
  the paired states. States with no reference count as ``unanswered_states``.
- ``joint_rmse_rad``: RMS of ``q - q_ref`` over every joint of every paired state.
- ``latency_*_ms``: for each command the plant reports as applied (a ``running``
  Status with ``applied_*``), ``applied_at_ns - stamp`` of the state it
  answers: the whole loop, state sampling to torque in force.
- ``state_drops``: states missing from the seq run ``0..max`` (the plant counts from 0).
- ``command_duplicates``: commands that answer a state an earlier command (lower
  seq) already answered; ``commands_unusable``: commands that are not one finite
  value per joint of the robot, or that answer a state the log does not have
  (the plant refuses them). Neither is a drop.
- ``command_drops``: the other commands in the log that never took effect (no
  applied report), excluding ``commands_in_flight_at_end``: those newer than the
  last applied command, which the run ended before they could take effect (at
  most as many as the plant says it still held, so a run in which nothing was
  ever applied counts every command as dropped).
- ``drops`` = ``state_drops + command_drops``.
- ``max_abs_torque_nm``: the largest applied joint torque (state ``effort``).
- ``duration_s``: span of the state stamps (run clock).

A metric without data (e.g. no applied command) is NaN; a check on it fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract.vocabulary import FinalStatus
from harness.log.reader import RunLog
from harness.model.dynamics import ee_position, pin_robot

Metrics = dict[str, float | int]

_U32 = 1 << 32


def ee_errors(log: RunLog, robot) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(state index, ref index, actual EE (N,3), error norm (N,)) for states paired with a reference."""
    si, ri = pair_states_references(log)
    if len(si) == 0:
        return si, ri, np.zeros((0, 3)), np.zeros(0)
    pr = pin_robot(robot)
    actual = np.array([ee_position(pr, q) for q in log.states.q[si]])
    err = np.linalg.norm(actual - log.references.ee[ri], axis=1)
    return si, ri, actual, err


def pair_states_references(log: RunLog) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (into states, into references) of states and the reference answering each."""
    # state_seq is u32 in the payload; compare modulo 2^32 so a (very) long run still pairs
    ref_of: dict[int, int] = {}
    for j, s in enumerate(log.references.state_seq.tolist()):
        ref_of[s % _U32] = j  # a repeated answer: the last one is what the controller used
    si, ri = [], []
    for i, s in enumerate(log.states.seq.tolist()):
        j = ref_of.get(s % _U32)
        if j is not None:
            si.append(i)
            ri.append(j)
    return np.asarray(si, dtype=np.int64), np.asarray(ri, dtype=np.int64)


@dataclass
class Applied:
    command_seq: np.ndarray
    state_seq: np.ndarray
    at_ns: np.ndarray
    latency_ns: np.ndarray  # at_ns - stamp of the answered state (NaN-free: unknown states are dropped)


def applied_commands(log: RunLog) -> Applied:
    """The plant's applied-command reports, one per command seq, with the state->torque latency."""
    stamp_of = {s % _U32: t for s, t in zip(log.states.seq.tolist(), log.states.stamp_ns.tolist())}
    seen: dict[int, tuple[int, int, int]] = {}
    for _stamp, _seq, st in log.statuses:
        if st.state != vocab.RUNNING:
            continue
        t_state = stamp_of.get(st.applied_state_seq)
        if t_state is None or st.applied_at_ns < t_state:
            continue  # names a state the log lacks, or a report that cannot be one (in force before sampled)
        seen[st.applied_command_seq] = (st.applied_state_seq, st.applied_at_ns, st.applied_at_ns - t_state)
    keys = sorted(seen)
    return Applied(
        command_seq=np.asarray(keys, dtype=np.int64),
        state_seq=np.asarray([seen[k][0] for k in keys], dtype=np.int64),
        at_ns=np.asarray([seen[k][1] for k in keys], dtype=np.int64),
        latency_ns=np.asarray([seen[k][2] for k in keys], dtype=np.int64),
    )


def _pending_at_end(log: RunLog) -> int | None:
    """The plant's count of commands received but not yet in force at the end (its final status), if reported."""
    for _t, _s, st in reversed(log.statuses):
        if st.node == vocab.PLANT and st.state in vocab.ENDED:
            final = FinalStatus.from_json(st.detail)
            return final.commands_pending if final is not None and final.commands_pending >= 0 else None
    return None


def _duplicates(cmd) -> np.ndarray:
    """Seqs of the commands answering a state that a command of lower seq answers too."""
    order = np.argsort(cmd.seq, kind="stable")
    _states, first = np.unique(cmd.state_seq[order] % _U32, return_index=True)
    later = np.ones(len(order), dtype=bool)
    later[first] = False
    return np.unique(cmd.seq[order][later])


def of_length(log: RunLog, nq: int) -> np.ndarray:
    """Which commands carry ``nq`` values (bool, per command): the reader keeps a command of any length."""
    cmd = log.commands
    if cmd.effort.ndim != 2 or cmd.effort.shape[1] != nq or len(cmd.lengths) != len(cmd):
        return np.zeros(len(cmd), dtype=bool)
    return cmd.lengths == nq


def usable(log: RunLog, nq: int) -> np.ndarray:
    """Which commands a plant of ``nq`` joints could apply: one finite value per joint, the test the plant makes
    (harness.transport.endpoint.command_problem), so that a refused command is neither judged nor a drop."""
    ok = of_length(log, nq)
    ok[ok] = np.all(np.isfinite(log.commands.effort[ok]), axis=1)
    return ok


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def compute_metrics(log: RunLog, robot) -> Metrics:
    m: Metrics = {}
    st, cmd = log.states, log.commands

    si, ri, _actual, err = ee_errors(log, robot)
    m["ee_rmse_m"] = _rms(err)
    m["ee_max_err_m"] = float(err.max()) if err.size else math.nan
    # a controller's references of another length than the states are its error, judged nowhere else: no number
    same = len(si) and log.references.q.shape[1:] == st.q.shape[1:]
    m["joint_rmse_rad"] = _rms(st.q[si] - log.references.q[ri]) if same else math.nan
    m["paired_states"] = int(len(si))
    m["unanswered_states"] = int(len(st) - len(si))

    applied = applied_commands(log)
    lat_ms = applied.latency_ns / 1e6
    m["latency_p50_ms"] = float(np.percentile(lat_ms, 50)) if lat_ms.size else math.nan
    m["latency_p99_ms"] = float(np.percentile(lat_ms, 99)) if lat_ms.size else math.nan
    m["latency_max_ms"] = float(lat_ms.max()) if lat_ms.size else math.nan
    m["commands_applied"] = int(len(applied.command_seq))

    seqs = np.unique(st.seq)
    m["state_drops"] = int(seqs[-1] + 1 - len(seqs)) if len(seqs) else 0
    cseqs = np.unique(cmd.seq)
    unknown = ~np.isin(cmd.state_seq % _U32, st.seq % _U32)
    duplicates, unusable = _duplicates(cmd), np.unique(cmd.seq[~usable(log, robot.nq) | unknown])
    m["command_duplicates"] = int(len(duplicates))
    m["commands_unusable"] = int(len(unusable))
    unapplied = np.setdiff1d(np.setdiff1d(cseqs, applied.command_seq), np.union1d(duplicates, unusable))
    last_applied = int(applied.command_seq.max()) if len(applied.command_seq) else -1
    in_flight = int(np.count_nonzero(unapplied > last_applied))
    pending = _pending_at_end(log)
    if pending is not None:  # the plant says how many it still held: the rest never took effect
        in_flight = min(in_flight, pending)
    m["command_drops"] = int(len(unapplied) - in_flight)
    m["commands_in_flight_at_end"] = in_flight
    m["drops"] = m["state_drops"] + m["command_drops"]

    m["states"] = int(len(st))
    m["commands"] = int(len(cmd))
    sev = [e.severity for _, _, e in log.events]
    m["events_warn"] = sev.count(vocab.WARN)
    m["events_error"] = sev.count(vocab.ERROR)
    m["max_abs_torque_nm"] = float(np.abs(st.effort).max()) if st.effort.size else math.nan
    m["duration_s"] = float((st.stamp_ns.max() - st.stamp_ns.min()) / 1e9) if len(st) else 0.0
    return m


def json_safe(metrics: Metrics) -> dict:
    """NaN (a metric without data) as None, so metrics.json and summaries stay strict JSON for other tools."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()}
