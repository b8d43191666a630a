"""``hil audit``: re-derive a run from its log and say what holds and what does not.

Steps, each one ``Check`` (pass / fail / skip with the reason; harness.evaluate.checks):

1. ``file``: the log is sound, as every log tool diagnoses it
   (``harness.log.integrity``: framing, footer and summary CRC, indexes, chunk
   and attachment CRCs). The file is always salvaged first
   (``harness.log.recover``) and everything below runs on what survived, so a
   truncated or corrupt log still gets every check its remains allow, and the
   report says what could not be verified.
2. ``messages``: each channel's message count and SHA-256 against the ``seal``
   record written when the run was scored (``harness.log.seal``); a log with no
   seal, or one that does not read, fails: nothing vouches for its messages.
   ``signature``: with a public key, the seal's Ed25519 signature over the seal,
   every metadata record and every attachment (``harness.log.signing``): the
   step that tells tampering from damage, since anyone can re-seal a log.
3. ``attachment <name>``: every attachment against the sha256 the runner
   recorded in the ``attachments`` metadata before the run started.
4. ``scenario``: the attached scenario text, with the run's overrides (seed,
   clock, plant), validates to exactly the effective scenario in the metadata.
5. ``reference``: every logged Reference equals, bit for bit, the attached
   ``reference.npz`` sample the controller was given.
6. ``commands``: the controller named by the scenario, rebuilt by the caller's
   ``recompute`` the way the controller process builds it (with the model files
   the log attached), answers the logged states in command order; its torques
   must equal the logged commands bit for bit in lockstep, within ``RT_ATOL`` in
   realtime. (The reference it tracks is the attached one, checked in step 5.)
7. ``metrics``: ``compute_metrics`` on the log against the recorded ``metrics``.
8. ``complete`` and ``refused``: the log against its scenario, as ``hil check``
   judges it (harness.evaluate.checks): the run went to its end, every state of
   the scenario is there but the injected drops, and nothing was refused on its
   namespace. A sealed log of a run cut short or forged into never passes.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from harness.contract import wire
from harness.contract.controllers import file_attachment_name
from harness.contract.errors import ScenarioError
from harness.contract.reference import JointReference, read_reference
from harness.contract.scenario import Scenario, anchor_files, parse_scenario
from harness.contract.vocabulary import Clock
from harness.evaluate.checks import check_log
from harness.evaluate.metrics import compute_metrics
from harness.evaluate.verdict import FAIL, PASS, SKIP, Check, Verdict
from harness.log import signing
from harness.log.reader import RunLog, read_log
from harness.log.recover import recover
from harness.log.seal import SEAL_VERSION, message_digests, parse_metrics_record, sha256
from harness.model.reference import compute_reference
from harness.model.robots import Robot, load_robot

RT_ATOL = 1e-6  # Nm: realtime recompute tolerance
RT_RTOL = 1e-9
METRIC_RTOL = 1e-12
_U32 = 1 << 32

# The controller, rebuilt the way its process builds it: (scenario, robot, reference) -> answer, where
# answer(state_seq, state) is the torque the process would publish. Handed in by the caller (the hil
# CLI passes controller.process.recompute_commands), so the harness never imports a controller.
Answer = Callable[[int, wire.JointState], np.ndarray]
Recompute = Callable[[Scenario, Robot, JointReference], Answer]


@dataclass
class AuditReport:
    path: Path
    items: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(i.verdict != FAIL for i in self.items)

    @property
    def readable(self) -> bool:
        """False when the file is not an MCAP at all (an audit of nothing: exit status 2)."""
        f = self.item("file")
        return not (f is not None and f.verdict == FAIL and f.detail.startswith("not readable"))

    def item(self, name: str) -> Check | None:
        return next((i for i in self.items if i.name == name), None)

    def add(self, name: str, verdict: Verdict, detail: str) -> None:
        self.items.append(Check(name, verdict, detail))

    def __str__(self) -> str:
        verified = [i.name for i in self.items if i.verdict == PASS]
        failed = [i.name for i in self.items if i.verdict == FAIL]
        unverified = [i.name for i in self.items if i.verdict == SKIP]
        head = "AUDIT PASS" if self.passed else "AUDIT FAIL"
        lines = [f"{head}  {self.path}", *(f"  {i.verdict.upper():4}  {i.name:24} {i.detail}" for i in self.items)]
        lines.append(f"verified: {', '.join(verified) or 'nothing'}")
        if failed:
            lines.append(f"failed: {', '.join(failed)}")
        if unverified:
            lines.append(f"could not verify: {', '.join(unverified)}")
        return "\n".join(lines)


# ------------------------------------------------------------------ steps


def _file(report: AuditReport, src: Path, tmp: Path) -> Path | None:
    fixed = tmp / "salvaged.mcap"
    try:
        rs = recover(src, fixed)
    except (OSError, ValueError) as exc:
        report.add("file", FAIL, f"not readable as MCAP: {exc}")
        return None
    if rs.damage is None:  # the diagnosis every log tool gives (harness.log.integrity)
        report.add("file", PASS, f"sound: complete, {rs.chunks} chunk(s) pass their CRC, {rs.messages} messages")
        return fixed
    lost = []
    if not rs.complete:
        lost.append(f"truncated ({rs.stopped_because}; {rs.bytes_lost} bytes lost)")
    if rs.chunks_corrupt:
        lost.append(f"{rs.chunks_corrupt} chunk(s) fail their CRC or do not decompress; their messages are lost")
    if rs.records_damaged or rs.resyncs:
        lost.append(f"{rs.records_damaged + rs.resyncs} damaged record(s) dropped")
    if rs.orphan_messages:
        lost.append(f"{rs.orphan_messages} message(s) without a channel")
    report.add("file", FAIL, f"damaged: {rs.damage}" + "".join(f"; {x}" for x in lost)
               + f"; checking the {rs.messages} messages that survive")
    return fixed


def _messages(report: AuditReport, log: RunLog, salvaged: Path) -> None:
    seal = log.metadata.get("seal")
    if not seal:  # nothing vouches for the messages: never a pass
        report.add("messages", FAIL, "no seal record (the run was not scored, the log was cut before it, or the "
                   "record is damaged): nothing vouches for the messages")
        return
    want_topics = {k.split(":", 1)[1] for k in seal if k.startswith("digest:")}
    try:
        counts = {t: int(seal.get(f"count:{t}", 0)) for t in want_topics}
    except ValueError:
        counts = None
    if seal.get("version") != SEAL_VERSION or not want_topics or counts is None:
        report.add("messages", FAIL, f"the seal record is unreadable (version {seal.get('version')!r}, "
                   f"{len(want_topics)} digest(s)): nothing vouches for the messages")
        return
    now = message_digests(salvaged)
    bad = []
    for topic in sorted(want_topics | set(now.counts)):
        n_want = counts.get(topic, 0)
        n_have = now.counts.get(topic, 0)
        if n_have != n_want:
            bad.append(f"{topic}: {n_have} messages, sealed {n_want}")
        elif now.record().get(f"digest:{topic}") != seal.get(f"digest:{topic}"):
            bad.append(f"{topic}: content differs from the sealed digest")
    if bad:
        report.add("messages", FAIL, "; ".join(bad))
    else:
        report.add("messages", PASS, f"{len(want_topics)} channel(s) match their sealed count and SHA-256")


def _signature(report: AuditReport, log: RunLog, public_key) -> None:
    seal = log.metadata.get("seal") or {}
    sig = seal.get("signature")
    if public_key is None:
        if sig:
            report.add("signature", SKIP, f"signed by key {seal.get('public_key', '?')[:16]}...; give its public key "
                       "(hil audit --key FILE.pub) to verify")
        else:
            report.add("signature", SKIP, "the seal is not signed: it shows damage, not tampering (hil run --sign-key)")
        return
    if not sig:
        report.add("signature", FAIL, "the seal is not signed, but a key was given: anyone could have sealed this log")
        return
    if seal.get("public_key") != signing.public_key_hex(public_key):
        report.add("signature", FAIL, f"signed by another key ({seal.get('public_key', '?')[:16]}...)")
        return
    if not signing.verify(public_key, signing.statement(seal, log.metadata, log.attachments), sig):
        report.add("signature", FAIL, "the signature does not match the log's seal, metadata or attachments: "
                   "changed after it was signed")
        return
    report.add("signature", PASS, "the seal, every metadata record and every attachment are as the key holder signed "
               "them (and the messages match the seal, above)")


def _attachments(report: AuditReport, log: RunLog) -> None:
    recorded = log.metadata.get("attachments")
    if not recorded:
        report.add("attachments", SKIP, "the log records no attachment hashes")
        return
    for name, want in sorted(recorded.items()):
        data = log.attachments.get(name)
        if data is None:
            report.add(f"attachment {name}", FAIL, "missing from the log")
        elif sha256(data) != want:
            report.add(f"attachment {name}", FAIL, f"sha256 {sha256(data)[:16]}... != recorded {want[:16]}... (replaced or altered)")
        else:
            report.add(f"attachment {name}", PASS, f"sha256 matches ({len(data)} B)")
    extra = sorted(set(log.attachments) - set(recorded))
    if extra:
        report.add("attachments", FAIL, f"not recorded at the start of the run: {', '.join(extra)}")


def _scenario(report: AuditReport, log: RunLog, resolve: bool) -> Scenario | None:
    meta = log.metadata.get("scenario", {})
    run = log.metadata.get("run", {})
    try:
        effective = Scenario.model_validate(json.loads(meta["effective"]), context={"resolve_controller": resolve})
    except Exception as exc:
        report.add("scenario", FAIL, f"no usable effective scenario in the metadata: {exc}")
        return None
    text = log.attachments.get("scenario.yaml")
    if text is None:
        report.add("scenario", SKIP, "no scenario attachment; using the metadata's effective scenario")
        return effective
    overrides = {"seed": int(run["seed"]) if "seed" in run else None, "clock": run.get("clock"), "plant": run.get("plant")}
    try:
        data = yaml.safe_load(text.decode())
        if isinstance(data, dict) and meta.get("file"):
            # relative controller files as the runner resolved them (without asking that they still exist)
            data = anchor_files(data, Path(meta["file"]).parent)
        attached = parse_scenario(yaml.safe_dump(data), "attachment scenario.yaml", overrides, robots=load_robot,
                                  resolve_controller=resolve)
    except (ScenarioError, yaml.YAMLError, UnicodeDecodeError) as exc:
        report.add("scenario", FAIL, f"attached scenario does not load: {exc}")
        return effective
    a, e = attached.model_dump(mode="json"), effective.model_dump(mode="json")
    if a != e:
        diff = sorted(k for k in set(a) | set(e) if a.get(k) != e.get(k))
        report.add("scenario", FAIL, f"attached scenario + overrides differs from the effective one in: {', '.join(diff)}")
    else:
        report.add("scenario", PASS, f"attachment + overrides {overrides} = effective scenario {effective.name}")
    return effective


def _attached_reference(log: RunLog) -> JointReference | str | None:
    """The attached reference; what is wrong with it when it does not read; None without one."""
    data = log.attachments.get("reference.npz")
    if data is None:
        return None
    try:
        return read_reference(data)
    except Exception as exc:  # numpy and zipfile raise several types for bytes that are not a reference
        return f"{type(exc).__name__}: {exc}"


def _reference(report: AuditReport, log: RunLog, ref: JointReference | str | None) -> None:
    if ref is None:
        report.add("reference", SKIP, "no reference.npz attachment")
        return
    if isinstance(ref, str):
        report.add("reference", FAIL, f"the attached reference.npz does not read ({ref})")
        return
    r = log.references
    if len(r) == 0:
        report.add("reference", SKIP, "no Reference messages in the log")
        return
    k = np.minimum(r.state_seq, len(ref.t) - 1)
    rows = np.flatnonzero(~(np.all(r.q == ref.q[k], axis=1) & np.all(r.dq == ref.dq[k], axis=1)
                            & np.all(r.ddq == ref.ddq[k], axis=1) & np.all(r.ee == ref.ee[k], axis=1)))
    if not len(rows):
        report.add("reference", PASS, f"{len(r)} logged references equal the attached reference bit for bit")
        return
    i = int(rows[0])
    report.add("reference", FAIL, f"{len(rows)} reference message(s) differ from the attachment; first: reference seq {r.seq[i]} "
               f"(state {r.state_seq[i]})")


def _with_attached_files(scenario: Scenario, log: RunLog, tmp: Path) -> Scenario:
    """The scenario with each controller file replaced by the bytes the run attached (their hash is checked
    above), not whatever file now sits at the recorded path."""
    update = {}
    for name in scenario.controller.file_fields:
        value = getattr(scenario.controller, name, None)
        data = log.attachments.get(file_attachment_name(name, value)) if value else None
        if data is not None:
            copy = tmp / file_attachment_name(name, value)
            copy.write_bytes(data)
            update[name] = str(copy)
    if not update:
        return scenario
    return scenario.model_copy(update={"controller": scenario.controller.model_copy(update=update)})


def _commands(report: AuditReport, log: RunLog, scenario: Scenario, ref: JointReference | None,
              recompute: Recompute | None) -> None:
    cmd = log.commands
    if len(cmd) == 0:
        report.add("commands", SKIP, "no commands in the log")
        return
    if recompute is None:
        report.add("commands", SKIP, "no controller to recompute with (audit_log was given none)")
        return
    robot = load_robot(scenario.robot)
    with tempfile.TemporaryDirectory(prefix="hil-audit-files-") as tmp:
        try:
            run_scenario = _with_attached_files(scenario, log, Path(tmp))
            jref = ref if ref is not None else compute_reference(scenario)  # no attachment: solve the path's IK again
            answer = recompute(run_scenario, robot, jref)  # files are read at construction
        except Exception as exc:
            report.add("commands", SKIP, f"cannot rebuild controller {scenario.controller.kind}: {type(exc).__name__}: {exc}")
            return
    st_of = {s % _U32: i for i, s in enumerate(log.states.seq.tolist())}
    # the latency each step planned for, as logged: a latency-aware controller measured it live
    delay_of = dict(zip((log.estimates.state_seq % _U32).tolist(), log.estimates.plan_delay_s.tolist()))
    exact = scenario.clock == Clock.LOCKSTEP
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
            tau = np.asarray(answer(k, st, delay_of.get(k % _U32)), dtype=np.float64)
        except Exception as exc:
            report.add("commands", FAIL, f"the controller raised on state {k}: {type(exc).__name__}: {exc}")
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
        report.add("commands", SKIP, f"no command could be paired with its state{note}")
    elif mismatched:
        report.add("commands", FAIL, f"{mismatched} of {n} recomputed command(s) differ (max {worst:.3g} Nm); first {first}")
    else:
        report.add("commands", PASS, f"{n} commands recomputed by {scenario.controller.kind} match {how}{note}")


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            return a is b
        fa, fb = float(a), float(b)
        if math.isnan(fa) or math.isnan(fb):
            return math.isnan(fa) and math.isnan(fb)
        return fa == fb or abs(fa - fb) <= METRIC_RTOL * max(abs(fa), abs(fb))
    return a == b


def _metrics(report: AuditReport, log: RunLog, scenario: Scenario, now: dict) -> None:
    rec = log.metadata.get("metrics")
    if not rec:
        report.add("metrics", SKIP, "no metrics record in the log (unsealed or cut)")
        return
    recorded = parse_metrics_record(rec)
    diff = [f"{k}: recorded {recorded.get(k)!r}, recomputed {now.get(k)!r}"
            for k in sorted(set(recorded) | set(now)) if not _same(recorded.get(k), now.get(k))]
    if diff:
        report.add("metrics", FAIL, f"{len(diff)} differ: " + "; ".join(diff[:4]))
    else:
        report.add("metrics", PASS, f"{len(recorded)} recorded metrics recomputed exactly")


def audit_log(path: str | Path, recompute: Recompute | None = None, public_key=None) -> AuditReport:
    """Every step of the module doc on the log at ``path``; ``recompute`` rebuilds the controller (step 6),
    ``public_key`` (harness.log.signing.load_public_key) verifies the seal's signature."""
    path = Path(path)
    report = AuditReport(path)
    with tempfile.TemporaryDirectory(prefix="hil-audit-") as tmp:
        salvaged = _file(report, path, Path(tmp))
        if salvaged is None:
            return report
        try:
            log = read_log(salvaged)
        except Exception as exc:
            report.add("log", FAIL, f"the salvaged log does not read: {exc}")
            return report
        log.path = path
        _messages(report, log, salvaged)
    _signature(report, log, public_key)
    _attachments(report, log)
    scenario = _scenario(report, log, resolve=recompute is not None)
    if scenario is None:
        return report
    attached = _attached_reference(log)
    _reference(report, log, attached)
    ref = attached if isinstance(attached, JointReference) else None
    _commands(report, log, scenario, ref, recompute)
    metrics = compute_metrics(log, load_robot(scenario.robot))  # once, for both steps below
    _metrics(report, log, scenario, metrics)
    _as_a_run(report, log, scenario, metrics)
    return report


def _as_a_run(report: AuditReport, log: RunLog, scenario: Scenario, metrics: dict) -> None:
    """The log against its scenario, as hil check judges it: it ran to its end, and nothing was refused."""
    for c in check_log(log, scenario=scenario, metrics=metrics):
        if c.name in ("complete", "refused"):
            report.items.append(c)
