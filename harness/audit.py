"""``hil audit``: re-derive a run from its log and say what holds and what does not.

Steps, each one ``AuditItem`` (ok / FAIL / skip with the reason):

1. ``file``: the MCAP is complete and every chunk passes its CRC. The file is
   always salvaged first (``harness.recover``) and everything below runs on
   what survived, so a truncated or corrupt log still gets every check its
   remains allow, and the report says what could not be verified.
2. ``messages``: each channel's message count and SHA-256 against the ``seal``
   record written when the run was scored (``harness.seal``).
3. ``attachment <name>``: every attachment against the sha256 the runner
   recorded in the ``attachments`` metadata before the run started.
4. ``scenario``: the attached scenario text, with the run's overrides (seed,
   clock, plant), validates to exactly the effective scenario in the metadata.
5. ``reference``: every logged Reference equals, bit for bit, the attached
   ``reference.npz`` sample the controller was given.
6. ``commands``: the controller named by the scenario, built fresh the way the
   controller process builds it, answers the logged states in command order
   through the process's own ``respond``; its torques must equal the logged
   commands bit for bit in lockstep, within ``RT_ATOL`` in realtime. (The
   reference it tracks is the attached one, checked in step 5.)
7. ``metrics``: ``compute_metrics`` on the log against the recorded ``metrics``.
"""

from __future__ import annotations

import io
import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from harness.runlog import RunLog, read_log
from harness.seal import message_digests, parse_metrics_record, sha256

Verdict = Literal["ok", "fail", "skip"]
RT_ATOL = 1e-6  # Nm: realtime recompute tolerance
RT_RTOL = 1e-9
METRIC_RTOL = 1e-12
_U32 = 1 << 32


@dataclass
class AuditItem:
    name: str
    verdict: Verdict
    detail: str

    def line(self) -> str:
        tag = {"ok": "ok  ", "fail": "FAIL", "skip": "skip"}[self.verdict]
        return f"  {tag}  {self.name:24} {self.detail}"


@dataclass
class AuditReport:
    path: Path
    items: list[AuditItem] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(i.verdict != "fail" for i in self.items)

    def item(self, name: str) -> AuditItem | None:
        return next((i for i in self.items if i.name == name), None)

    def add(self, name: str, verdict: Verdict, detail: str) -> None:
        self.items.append(AuditItem(name, verdict, detail))

    def __str__(self) -> str:
        verified = [i.name for i in self.items if i.verdict == "ok"]
        failed = [i.name for i in self.items if i.verdict == "fail"]
        unverified = [i.name for i in self.items if i.verdict == "skip"]
        head = "AUDIT PASS" if self.passed else "AUDIT FAIL"
        lines = [f"{head}  {self.path}", *(i.line() for i in self.items)]
        lines.append(f"verified: {', '.join(verified) or 'nothing'}")
        if failed:
            lines.append(f"failed: {', '.join(failed)}")
        if unverified:
            lines.append(f"could not verify: {', '.join(unverified)}")
        return "\n".join(lines)


# ------------------------------------------------------------------ steps


def _file(report: AuditReport, src: Path, tmp: Path) -> Path | None:
    from harness.recover import recover

    fixed = tmp / "salvaged.mcap"
    try:
        rs = recover(src, fixed)
    except (OSError, ValueError) as exc:
        report.add("file", "fail", f"not readable as MCAP: {exc}")
        return None
    problems = []
    if not rs.complete:
        problems.append(f"truncated ({rs.stopped_because}; {rs.bytes_lost} bytes lost)")
    if rs.chunks_corrupt:
        problems.append(f"{rs.chunks_corrupt} chunk(s) fail their CRC or do not decompress (tampered or damaged); their messages are lost")
    if rs.orphan_messages:
        problems.append(f"{rs.orphan_messages} message(s) without a channel")
    if problems:
        report.add("file", "fail", "; ".join(problems) + f"; checking the {rs.messages} messages that survive")
    else:
        report.add("file", "ok", f"complete, {rs.chunks} chunk(s) pass their CRC, {rs.messages} messages")
    return fixed


def _messages(report: AuditReport, log: RunLog, salvaged: Path) -> None:
    seal = log.metadata.get("seal")
    if not seal:
        report.add("messages", "skip", "no seal record (the run was not scored, or the log was cut before it)")
        return
    now = message_digests(salvaged)
    want_topics = {k.split(":", 1)[1] for k in seal if k.startswith("digest:")}
    bad = []
    for topic in sorted(want_topics | set(now.counts)):
        n_want = int(seal.get(f"count:{topic}", 0))
        n_have = now.counts.get(topic, 0)
        if n_have != n_want:
            bad.append(f"{topic}: {n_have} messages, sealed {n_want}")
        elif now.record().get(f"digest:{topic}") != seal.get(f"digest:{topic}"):
            bad.append(f"{topic}: content differs from the sealed digest")
    if bad:
        report.add("messages", "fail", "; ".join(bad))
    else:
        report.add("messages", "ok", f"{len(want_topics)} channel(s) match their sealed count and SHA-256")


def _attachments(report: AuditReport, log: RunLog) -> None:
    recorded = log.metadata.get("attachments")
    if not recorded:
        report.add("attachments", "skip", "the log records no attachment hashes")
        return
    for name, want in sorted(recorded.items()):
        data = log.attachments.get(name)
        if data is None:
            report.add(f"attachment {name}", "fail", "missing from the log")
        elif sha256(data) != want:
            report.add(f"attachment {name}", "fail", f"sha256 {sha256(data)[:16]}... != recorded {want[:16]}... (replaced or altered)")
        else:
            report.add(f"attachment {name}", "ok", f"sha256 matches ({len(data)} B)")
    extra = sorted(set(log.attachments) - set(recorded))
    if extra:
        report.add("attachments", "fail", f"not recorded at the start of the run: {', '.join(extra)}")


def _scenario(report: AuditReport, log: RunLog):
    from harness.scenario import Scenario, ScenarioError, parse_scenario

    meta = log.metadata.get("scenario", {})
    run = log.metadata.get("run", {})
    try:
        effective = Scenario.model_validate(json.loads(meta["effective"]))
    except Exception as exc:
        report.add("scenario", "fail", f"no usable effective scenario in the metadata: {exc}")
        return None
    text = log.attachments.get("scenario.yaml")
    if text is None:
        report.add("scenario", "skip", "no scenario attachment; using the metadata's effective scenario")
        return effective
    overrides = {"seed": int(run["seed"]) if "seed" in run else None, "clock": run.get("clock"), "plant": run.get("plant")}
    try:
        attached = parse_scenario(text.decode(), "attachment scenario.yaml", overrides)
    except ScenarioError as exc:
        report.add("scenario", "fail", f"attached scenario does not load: {exc}")
        return effective
    a, e = _resolved(attached, meta.get("file", "")).model_dump(mode="json"), effective.model_dump(mode="json")
    if a != e:
        diff = sorted(k for k in set(a) | set(e) if a.get(k) != e.get(k))
        report.add("scenario", "fail", f"attached scenario + overrides differs from the effective one in: {', '.join(diff)}")
    else:
        report.add("scenario", "ok", f"attachment + overrides {overrides} = effective scenario {effective.name}")
    return effective


def _resolved(sc, file: str):
    """``sc`` with a relative controller model path resolved against the scenario file's folder, as load_scenario does."""
    model = getattr(sc.controller, "model", None)
    if not model or Path(model).is_absolute() or not file:
        return sc
    full = str((Path(file).parent / model).resolve())
    return sc.model_copy(update={"controller": sc.controller.model_copy(update={"model": full})})


def _reference_arrays(log: RunLog) -> dict[str, np.ndarray] | None:
    data = log.attachments.get("reference.npz")
    if data is None:
        return None
    with np.load(io.BytesIO(data)) as f:
        return {k: f[k] for k in f.files}


def _reference(report: AuditReport, log: RunLog, ref: dict | None) -> None:
    if ref is None:
        report.add("reference", "skip", "no reference.npz attachment")
        return
    r = log.references
    if len(r) == 0:
        report.add("reference", "skip", "no Reference messages in the log")
        return
    last = len(ref["t"]) - 1
    k = np.minimum(r.state_seq, last)
    same = [np.array_equal(getattr(r, a), ref[b][k]) for a, b in (("q", "q"), ("dq", "dq"), ("ddq", "ddq"), ("ee", "ee"))]
    if all(same):
        report.add("reference", "ok", f"{len(r)} logged references equal the attached reference bit for bit")
        return
    rows = np.flatnonzero(~(np.all(r.q == ref["q"][k], axis=1) & np.all(r.dq == ref["dq"][k], axis=1)
                            & np.all(r.ddq == ref["ddq"][k], axis=1) & np.all(r.ee == ref["ee"][k], axis=1)))
    i = int(rows[0]) if len(rows) else 0
    report.add("reference", "fail", f"{len(rows)} reference message(s) differ from the attachment; first: reference seq {r.seq[i]} "
               f"(state {r.state_seq[i]})")


def _rebuild(scenario, robot, ref):
    """The controller as the controller process builds it (controller/process.py)."""
    from controller.kinds import make_controller

    return make_controller(scenario.controller, robot, dt=1.0 / scenario.control_rate_hz, seed=scenario.seed, ref=ref)


def _answer(ctrl, ref, seq: int, st) -> np.ndarray:
    """The command the controller process would publish for state ``seq`` (its own ``respond``)."""
    from controller.process import respond

    return np.asarray(respond(ctrl, ref, seq, st, None)[0].effort, dtype=np.float64)


def _commands(report: AuditReport, log: RunLog, scenario, ref: dict | None) -> None:
    from harness import wire
    from harness.paths import JointReference
    from harness.reference_file import compute_reference
    from harness.robots import load_robot

    cmd = log.commands
    if len(cmd) == 0:
        report.add("commands", "skip", "no commands in the log")
        return
    robot = load_robot(scenario.robot)
    model = log.attachments.get("model.npz")
    if model is not None and hasattr(scenario.controller, "model"):
        # recompute with the model the run used (its bytes are in the log, their hash checked above),
        # not with whatever file now sits at the recorded path

        with tempfile.NamedTemporaryFile(suffix=".npz", delete=False) as f:
            f.write(model)
        scenario = scenario.model_copy(update={"controller": scenario.controller.model_copy(update={"model": f.name})})
    try:
        jref = (JointReference(t=ref["t"], q=ref["q"], dq=ref["dq"], ddq=ref["ddq"], ee=ref["ee"]) if ref is not None
                else compute_reference(scenario))  # no attachment: solve the path's IK again
        ctrl = _rebuild(scenario, robot, jref)
    except Exception as exc:
        report.add("commands", "skip", f"cannot rebuild controller {scenario.controller.kind}: {type(exc).__name__}: {exc}")
        return
    finally:
        if model is not None and hasattr(scenario.controller, "model"):
            Path(scenario.controller.model).unlink(missing_ok=True)  # read at construction; not needed after
    st_of = {s % _U32: i for i, s in enumerate(log.states.seq.tolist())}
    exact = scenario.clock == "lockstep"
    n, skipped, mismatched, worst, first = 0, 0, 0, 0.0, None
    s = log.states
    for i in np.argsort(cmd.seq, kind="stable"):  # the order the controller answered in
        k = int(cmd.state_seq[i])
        si = st_of.get(k)
        if si is None:
            skipped += 1
            continue
        st = wire.JointState(int(s.stamp_ns[si]), s.names, s.q[si], s.dq[si], s.effort[si])
        try:
            tau = _answer(ctrl, jref, k, st)
        except Exception as exc:
            report.add("commands", "fail", f"the controller raised on state {k}: {type(exc).__name__}: {exc}")
            return
        got = cmd.effort[i]
        n += 1
        ok = tau.tobytes() == got.tobytes() if exact else bool(np.allclose(tau, got, rtol=RT_RTOL, atol=RT_ATOL))
        if not ok:
            mismatched += 1
            d = float(np.nanmax(np.abs(tau - got))) if np.all(np.isfinite(got)) else math.inf
            worst = max(worst, d)
            if first is None:
                first = f"command seq {cmd.seq[i]} (state {k}): logged {got.tolist()}, recomputed {tau.tolist()}"
    how = "bit for bit" if exact else f"within {RT_ATOL:g} Nm"
    note = f" ({skipped} without their state in the log)" if skipped else ""
    if n == 0:
        report.add("commands", "skip", f"no command could be paired with its state{note}")
    elif mismatched:
        report.add("commands", "fail", f"{mismatched} of {n} recomputed command(s) differ (max {worst:.3g} Nm); first {first}")
    else:
        report.add("commands", "ok", f"{n} commands recomputed by {scenario.controller.kind} match {how}{note}")


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            return a is b
        fa, fb = float(a), float(b)
        if math.isnan(fa) or math.isnan(fb):
            return math.isnan(fa) and math.isnan(fb)
        return fa == fb or abs(fa - fb) <= METRIC_RTOL * max(abs(fa), abs(fb))
    return a == b


def _metrics(report: AuditReport, log: RunLog, scenario) -> None:
    from harness.metrics import compute_metrics
    from harness.robots import load_robot

    rec = log.metadata.get("metrics")
    if not rec:
        report.add("metrics", "skip", "no metrics record in the log (unsealed or cut)")
        return
    recorded = parse_metrics_record(rec)
    now = compute_metrics(log, load_robot(scenario.robot))
    diff = [f"{k}: recorded {recorded.get(k)!r}, recomputed {now.get(k)!r}"
            for k in sorted(set(recorded) | set(now)) if not _same(recorded.get(k), now.get(k))]
    if diff:
        report.add("metrics", "fail", f"{len(diff)} differ: " + "; ".join(diff[:4]))
    else:
        report.add("metrics", "ok", f"{len(recorded)} recorded metrics recomputed exactly")


def audit_log(path: str | Path) -> AuditReport:
    path = Path(path)
    report = AuditReport(path)
    with tempfile.TemporaryDirectory(prefix="hil-audit-") as tmp:
        salvaged = _file(report, path, Path(tmp))
        if salvaged is None:
            return report
        try:
            log = read_log(salvaged)
        except Exception as exc:
            report.add("log", "fail", f"the salvaged log does not read: {exc}")
            return report
        log.path = path
        _messages(report, log, salvaged)
    _attachments(report, log)
    scenario = _scenario(report, log)
    if scenario is None:
        return report
    ref = _reference_arrays(log)
    _reference(report, log, ref)
    _commands(report, log, scenario, ref)
    _metrics(report, log, scenario)
    return report
