"""Running a suite: jobs in parallel worker processes, live progress, regressions, reports.

Each job is ``python -m harness.run.worker`` (its own process; each run it
makes uses a fresh namespace and ports, so jobs never meet). A worker that
exits non-zero, dies or outlives its time budget marks its job ``error`` with
the tail of its stderr; the other jobs go on.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import queue
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import fields
from pathlib import Path
from typing import Callable, Protocol

from pydantic import BaseModel, ConfigDict, TypeAdapter, ValidationError

from harness.contract import vocabulary as vocab
from harness.contract.criteria import FAILURE
from harness.contract.errors import ClusterError, SuiteError
from harness.contract.files import load_json, load_yaml
from harness.contract.plants import PLANTS
from harness.contract.scenario import declared_expectation
from harness.contract.vocabulary import Clock
from harness.evaluate.baseline import Baseline, compare, load_baseline, tolerances_from, write_baseline
from harness.evaluate.results import JobResult, SuiteResult, WorkerResult
from harness.evaluate.verdict import ERROR, FAIL, PASS, Verdict
from harness.present.history import history_folder, load_nights, record_night
from harness.present.suite_report import write_reports, write_summary
from harness.run.processes import tail
from harness.run.suite import Job, Suite, load_suite, read_suite_spec

STDERR_TAIL = 40


def job_budget_s(job: Job) -> float:
    """Wall time a job may take before it is killed: the runner's own budget plus start-up slack, per run."""
    return job.repeat * (job.duration_s * (1.0 if job.clock == Clock.REALTIME else 5.0) + 180.0)


class Workers:
    """The worker processes running now, so that a stop request reaches every one of them."""

    def __init__(self) -> None:
        self._live: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self.stopping = threading.Event()

    def start(self, cmd: list[str], stderr, serving: bool = False) -> subprocess.Popen | None:
        """``cmd`` as a worker process; ``serving``: a long-lived one (``--serve``), jobs on its stdin."""
        with self._lock:
            if self.stopping.is_set():
                return None
            pipes = {"stdin": subprocess.PIPE, "stdout": subprocess.PIPE} if serving else {"stdout": subprocess.DEVNULL}
            p = subprocess.Popen(cmd, stderr=stderr, start_new_session=True, **pipes)
            self._live.add(p)
            return p

    def done(self, p: subprocess.Popen) -> None:
        with self._lock:
            self._live.discard(p)

    def stop_all(self, signum: int = signal.SIGTERM) -> None:
        """Ask every running worker to stop in order (each stops its run, seals its log and reports)."""
        with self._lock:
            self.stopping.set()
            for p in self._live:
                if p.poll() is None:
                    p.send_signal(signum)


STOPPED = "stopped"  # a job's status when the suite was stopped before it started


class ServingWorker:
    """One job slot's long-lived worker (``python -m harness.run.worker --serve``): its imports and its warm
    server for the runs' processes are kept from one job to the next. Started on the first job, and again
    after one it did not survive; ``run`` returns the job's exit status as the per-job process would."""

    def __init__(self, workers: Workers) -> None:
        self.workers = workers
        self.proc: subprocess.Popen | None = None

    def run(self, argv: list[str], stderr: Path, budget_s: float) -> int | None | str:
        """The job's exit status; None when it ran out of ``budget_s`` (the worker is killed); STOPPED when the
        suite was stopped before it could start."""
        if self.workers.stopping.is_set():
            return STOPPED
        if self.proc is None or self.proc.poll() is not None:
            self.proc = self.workers.start([sys.executable, "-m", "harness.run.worker", "--serve"], subprocess.DEVNULL,
                                           serving=True)
            if self.proc is None:
                return STOPPED
        p = self.proc
        try:
            p.stdin.write(json.dumps({"argv": argv, "stderr": str(stderr)}).encode() + b"\n")
            p.stdin.flush()
        except OSError:  # it died between jobs: a new one takes the job
            p.wait()
            self._drop()
            return self.run(argv, stderr, budget_s)
        ready, _, _ = select.select([p.stdout], [], [], budget_s)
        line = p.stdout.readline() if ready else None
        if line is None:
            p.kill()
            p.wait()
            self._drop()
            return None
        if not line:  # it died with the job: its status, as a per-job worker's
            rc = p.wait()
            self._drop()
            return rc
        return json.loads(line)["rc"]

    def _drop(self) -> None:
        if self.proc is not None:
            self.workers.done(self.proc)
            self.proc = None

    def close(self) -> None:
        """End the worker: its stdin closes, it finishes and exits."""
        p = self.proc
        if p is not None:
            try:
                p.stdin.close()
                p.wait(30)
            except (OSError, subprocess.TimeoutExpired):
                p.kill()
                p.wait()
            self._drop()


ARM_PLANTS = frozenset(n for n, k in PLANTS.items() if k.arm)  # one run at a time per arm


def arm_of(job: Job) -> str | None:
    """The kind of arm a job holds while it runs, or None (a simulation runs anywhere)."""
    return job.plant if job.plant in ARM_PLANTS else None


def parse_arms(specs: list[str] | None) -> dict[str, list[str]]:
    """``["fr3=172.16.0.2", "fr3=172.16.0.3"]`` -> ``{"fr3": [both addresses]}``; a bad one is a SuiteError."""
    arms: dict[str, list[str]] = {}
    for spec in specs or []:
        kind, eq, ip = spec.partition("=")
        kind, ip = kind.strip(), ip.strip()
        if not eq or kind not in ARM_PLANTS or not ip or any(c.isspace() or c in ",;=" for c in ip):
            raise SuiteError(f"--arm {spec!r}: expected NAME=ROBOT_IP with NAME one of {', '.join(sorted(ARM_PLANTS))} "
                             "(e.g. --arm fr3=172.16.0.2)")
        arms.setdefault(kind, []).append(ip)
    return arms


class ArmPool:
    """The arms one machine drives: a job takes an address for its run and gives it back, so each arm runs
    one scenario at a time."""

    def __init__(self, arms: dict[str, list[str]]) -> None:
        self._free: dict[str, queue.Queue[str]] = {}
        for kind, ips in arms.items():
            q: queue.Queue[str] = queue.Queue()
            for ip in ips:
                q.put(ip)
            self._free[kind] = q

    def kinds(self) -> set[str]:
        return set(self._free)

    @contextlib.contextmanager
    def take(self, kind: str | None) -> Iterator[str | None]:
        if kind is None or kind not in self._free:
            yield None
            return
        ip = self._free[kind].get()
        try:
            yield ip
        finally:
            self._free[kind].put(ip)


def run_job(job: Job, out: Path, workers: Workers | None = None, robot_ip: str | None = None,
            serving: ServingWorker | None = None) -> JobResult:
    """One job as ``python -m harness.run.worker`` in ``out`` (runs/, jobs/); ``robot_ip``: the arm it holds;
    ``serving``: on that long-lived worker instead of a process of its own."""
    workers = workers or Workers()
    t0 = time.monotonic()
    base = JobResult.could_not_run(job, expect=declared_expectation(job.scenario_path), worker="local",
                                   scenario_digest=scenario_digest(job))
    if job.error:
        if base.expect == ERROR:  # refused before it could run, as the scenario asks
            base.verdict, base.outcome, base.problems = PASS, vocab.REFUSED, [f"refused as expected: {job.error}"]
            return base
        base.error = job.error
        return base
    jobs_dir = out / "jobs"
    jobs_dir.mkdir(parents=True, exist_ok=True)
    result_path = jobs_dir / f"{job.id}.json"
    log = jobs_dir / f"{job.id}.stderr.txt"
    argv = ["--scenario", str(job.scenario_path), "--out", str(out / "runs"), "--result", str(result_path)]
    for k, v in job.overrides.items():
        argv += [f"--{k}", str(v)]
    if robot_ip:
        argv += ["--robot-ip", robot_ip]
    rc = serving.run(argv, log, job_budget_s(job)) if serving is not None else _run_in_own_process(argv, log, job,
                                                                                                  workers)
    if rc == STOPPED:
        base.error = "not run: the suite was stopped first"
        return base
    base.wall_s = time.monotonic() - t0
    if rc not in (0, 128 + signal.SIGTERM, 128 + signal.SIGINT) or not result_path.is_file():
        why = "killed after exceeding its time budget" if rc is None else (
            f"worker died by signal {-rc}" if rc < 0 else f"worker exited with code {rc}")
        base.error = f"{why}\n{tail(log, STDERR_TAIL)}".strip()
        return base
    w = WorkerResult.from_dict(json.loads(result_path.read_text()))
    if w.outcome == vocab.INTERRUPTED:
        base.error = "interrupted: the suite was stopped while this scenario ran (its log is sealed as interrupted)"
        base.run_dir, base.log_path, base.outcome = w.run_dir, w.log_path, w.outcome
        return base
    return JobResult.of_worker(job, w, base.wall_s, worker="local", scenario_digest=base.scenario_digest)


def scenario_digest(job: Job) -> str:
    """What defines the job's scenario: its file's bytes and the suite entry's overrides ("" when unreadable)."""
    try:
        data = job.scenario_path.read_bytes()
    except OSError:
        return ""
    return hashlib.sha256(data + json.dumps(job.overrides, sort_keys=True).encode()).hexdigest()[:16]


def _run_in_own_process(argv: list[str], log: Path, job: Job, workers: Workers) -> int | None | str:
    """The job as a worker process of its own: its exit status, None when it ran out of its budget."""
    with open(log, "wb") as err:
        p = workers.start([sys.executable, "-m", "harness.run.worker", *argv], err)
        if p is None:
            return STOPPED
        try:
            return p.wait(job_budget_s(job))
        except subprocess.TimeoutExpired:
            p.kill()  # its runner's liveliness token goes with it: the plant and controller stop too
            p.wait()
            return None
        finally:
            workers.done(p)


class Progress:
    """done/total, failures so far and an estimate of the time left; one line per finished job."""

    def __init__(self, total: int, jobs: int, say: Callable[[str], None], live: bool) -> None:
        self.total, self.jobs, self.say, self.live = total, jobs, say, live
        self.done = 0
        self.failed = 0
        self.walls: list[float] = []
        self.t0 = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick, daemon=True) if live else None
        if self._ticker:
            self._ticker.start()

    def left_s(self) -> float | None:
        if not self.walls:
            return None
        per = sum(self.walls) / len(self.walls)
        return per * (self.total - self.done) / self.jobs

    def status(self) -> str:
        left = self.left_s()
        eta = f"~{left:.0f} s left" if left is not None else "estimating time left"
        return f"[{self.done}/{self.total}] {self.failed} failed, {time.monotonic() - self.t0:.0f} s elapsed, {eta}"

    def finished(self, r: JobResult) -> None:
        with self._lock:
            self.done += 1
            self.walls.append(r.wall_s)
            if not r.ok:
                self.failed += 1
            what = ("XFAIL" if r.verdict == PASS and r.expect == FAILURE else r.verdict.upper()) + (
                f" {r.repeat['passes']}/{r.repeat['runs']}" if r.repeat else "") + (
                " +REGRESSED" if r.regressions else "") + (f" (attempt {r.attempts}, {r.worker})" if r.attempts > 1 else "")
            first = ""
            if r.verdict == ERROR:
                first = " - " + r.error.splitlines()[-1][:120] if r.error else ""
            elif r.failed_checks:
                first = " - " + r.failed_checks[0]["message"][:120]
            elif r.regressions:
                first = " - " + str(r.regressions[0]["text"])[:120]
            self.say(("\r\033[K" if self.live else "") + f"{self.status()}  {r.id}: {what} ({r.wall_s:.1f} s){first}")

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            with self._lock:
                sys.stderr.write("\r\033[K" + self.status())
                sys.stderr.flush()

    def close(self) -> None:
        self._stop.set()
        if self.live:
            sys.stderr.write("\r\033[K")


def _attach_regressions(r: JobResult, base: Baseline, tol: dict) -> None:
    entry = base.scenarios.get(r.id)
    r.baseline_entry_digest = "" if entry is None else hashlib.sha256(
        json.dumps(entry, sort_keys=True).encode()).hexdigest()[:16]
    if r.verdict == ERROR:
        return
    regs = compare(r.id, r.metrics, base, tol)
    if regs is None:
        r.baseline = "new"
        return
    r.baseline = "compared"
    r.regressions = [{"metric": g.metric, "baseline": g.baseline, "value": g.value, "allowed": g.allowed, "text": str(g)}
                     for g in regs]


def _relay_stop(interrupt: threading.Event, workers: Workers) -> None:
    while not workers.stopping.is_set():
        if interrupt.wait(0.2):
            workers.stop_all(signal.SIGTERM)
            return


class Engine(Protocol):
    """Where a suite's jobs run when not here: harness.run.cluster.ClusterRun (made by the CLI, so this module
    never imports Dask)."""

    address: str
    nthreads: int

    def results(self, todo: list[Job], out: Path,
                interrupt: threading.Event | None) -> Iterator[tuple[Job, JobResult]]: ...

    def close(self) -> None: ...


class _Row(BaseModel):
    """What the reports read of a kept check or regression: a summary.json is a file anyone can edit."""

    model_config = ConfigDict(extra="allow")


class _CheckRow(_Row):
    name: str
    verdict: Verdict
    passed: bool
    message: str


class _RegressionRow(_Row):
    text: str


_JOB_RESULT = TypeAdapter(JobResult)


def _kept_result(d: object) -> JobResult:
    """A summary row as a JobResult, every field of the type the reports read (ValueError otherwise)."""
    if not isinstance(d, dict):
        raise ValueError(f"a scenario entry is {type(d).__name__}, not a mapping")
    known = {f.name for f in fields(JobResult)}
    r = _JOB_RESULT.validate_python({k: v for k, v in d.items() if k in known})
    for c in r.checks:
        _CheckRow.model_validate(c)
    for g in r.regressions:
        _RegressionRow.model_validate(g)
    return r


def finished_in(out: Path) -> tuple[str, dict[str, JobResult]]:
    """The suite's name and the jobs an earlier run of it finished in ``out`` (pass or fail; an error runs
    again), by id."""
    p = out / "summary.json"
    if not out.is_dir():
        raise SuiteError(f"--resume {out}: no such folder")
    if not p.exists():
        raise SuiteError(f"--resume {out}: no summary.json in it (not the output folder of a suite)")
    doc = load_json(p, SuiteError, what="suite summary")
    try:
        if not isinstance(doc, dict) or not isinstance(doc.get("scenarios"), list) or "suite" not in doc:
            raise ValueError("no suite name and scenario list")
        done = [_kept_result(d) for d in doc["scenarios"]]
        name = str(doc["suite"])
    except (ValueError, ValidationError) as exc:  # ValidationError is a ValueError; its text is many lines
        why = (str(exc).splitlines() or ["?"])[0] if not isinstance(exc, ValidationError) else \
            f"{exc.error_count()} field(s) of the wrong type, e.g. {'.'.join(map(str, exc.errors()[0]['loc']))}"
        raise SuiteError(f"--resume {out}: its summary.json is not a suite summary ({why})") from None
    return name, {r.id: r for r in done if r.verdict in (PASS, FAIL)}


def _suite_name(path: Path) -> str | None:
    try:
        raw = load_yaml(path, SuiteError, what="suite")
    except SuiteError:
        return None
    return str(raw["name"]) if isinstance(raw, dict) and "name" in raw else None


def output_folder(out: Path, flag: str = "--out") -> Path:
    """``out`` made (if need be) and checked writable before a suite writes anything: one line, not a traceback."""
    if out.exists() and not out.is_dir():
        raise SuiteError(f"{flag} {out}: a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".hil-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SuiteError(f"{flag} {out}: cannot write there: {exc.strerror or exc}") from None
    return out


def _local_results(todo: list[Job], jobs: int, out: Path, workers: Workers,
                   arms: ArmPool, cold: bool = False) -> Iterator[tuple[Job, JobResult]]:
    """Each job slot (a thread) keeps one serving worker for all its jobs; ``cold``: a process per job."""
    slots = threading.local()
    serving: list[ServingWorker] = []

    def one(j: Job) -> JobResult:
        if not cold and getattr(slots, "worker", None) is None:
            slots.worker = ServingWorker(workers)
            serving.append(slots.worker)
        with arms.take(arm_of(j)) as ip:
            return run_job(j, out, workers, robot_ip=ip, serving=None if cold else slots.worker)

    try:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(one, j): j for j in todo}
            for fut in as_completed(futures):
                j = futures[fut]
                try:
                    yield j, fut.result()
                except Exception as exc:  # a bug in the suite runner itself: still report the job
                    yield j, JobResult.could_not_run(j, error=f"{type(exc).__name__}: {exc}")
    finally:
        for w in serving:
            w.close()


def missing_arms(todo: list[Job], have: set[str], where: str, hint: str) -> None:
    need: dict[str, list[str]] = {}
    for j in todo:
        kind = arm_of(j)
        if kind and kind not in have and not j.error:
            need.setdefault(kind, []).append(j.id)
    if need:
        parts = [f"{len(ids)} scenario(s) need an {kind} arm ({', '.join(ids)}) and {where} has none" for kind, ids in
                 sorted(need.items())]
        raise SuiteError("; ".join(parts) + f"; {hint}")


def run_suite(path: str | Path, *, jobs: int = 2, out: str | Path | None = None, baseline: str | Path | None = None,
              update_baseline: bool = False, say: Callable[[str], None] = lambda s: None,
              live: bool | None = None, interrupt: threading.Event | None = None, cluster: Engine | None = None,
              arms: dict[str, list[str]] | None = None, resume: str | Path | None = None,
              history: str | Path | None = None, cold: bool = False) -> SuiteResult:
    """Every job of the suite, ``jobs`` at a time here or on ``cluster`` (a Dask scheduler's); the report for
    all that ran. ``interrupt`` (set on SIGINT or SIGTERM) stops the workers in order, starts no more jobs, and
    reports what finished. ``arms``: the arms this machine drives, by kind (local runs only; a cluster's
    workers bring their own). ``resume``: a previous output folder of this suite; only the jobs it did not
    finish run, into it. ``history``: a folder that keeps each complete night's summary; the report plots the
    last nights from it."""
    started = _dt.datetime.now()
    path = Path(path)
    nights_dir = history_folder(Path(history)) if history else None
    out, suite, kept = _open_suite(path, out, resume, started, interrupt)
    todo = [j for j in suite.jobs if j.id not in kept]
    live = sys.stderr.isatty() if live is None else live
    baseline_path = Path(baseline) if baseline else None
    compare_to = baseline_path if (baseline_path and not update_baseline) else None
    base_obj = load_baseline(compare_to) if compare_to else None  # a bad baseline file fails before any run
    tol = tolerances_from(suite.spec.tolerances, base_obj.tolerances) if base_obj else {}
    workers = Workers()
    by_id: dict[str, JobResult] = dict(kept)
    pool = ArmPool(arms or {})
    address = cluster.address if cluster is not None else None
    if cluster is not None:
        source = cluster.results(todo, out, interrupt)  # needs an arm no worker has: fails on the first next()
        slots = cluster.nthreads
    else:
        missing_arms(todo, pool.kinds(), "this machine", "give each arm with --arm NAME=ROBOT_IP (or run the suite "
                      "with --cluster on workers that own one)")
        slots = max(1, min(jobs, len(todo)))
        source = _local_results(todo, slots, out, workers, pool, cold)
    where = f"on {address} ({slots} worker thread(s))" if address else f"{slots} at a time"
    again = f", {len(kept)} kept from {out}" if resume is not None else ""
    say(f"suite {suite.spec.name}: {len(todo)} scenario(s){again}, {where}, output {out}")
    progress = Progress(len(todo), slots, say, live)
    t0 = time.monotonic()
    relay = threading.Thread(target=_relay_stop, args=(interrupt, workers), daemon=True) if interrupt else None
    if relay is not None:
        relay.start()

    def result(lost: str = "") -> SuiteResult:
        done = [by_id[j.id] for j in suite.jobs if j.id in by_id]
        stopped = bool(interrupt is not None and interrupt.is_set())
        return SuiteResult(suite.spec.name, out, done, time.monotonic() - t0, slots,
                           str(baseline_path) if baseline_path else None,
                           started_at=started.isoformat(timespec="seconds"), interrupted=stopped,
                           not_run=len(suite.jobs) - len(done), cluster=address, lost=lost,
                           resumed_from=str(out) if resume is not None else None,
                           baseline_digest=_digest(baseline_path))

    try:
        for _j, r in source:
            if r.error.startswith("not run"):
                continue
            if base_obj is not None:
                _attach_regressions(r, base_obj, tol)
            by_id[r.id] = r
            progress.finished(r)
            write_summary(result())  # what finished survives whatever ends the suite next
    except ClusterError as exc:
        progress.close()
        res = result(lost=str(exc))
        write_reports(res)
        raise ClusterError(f"{exc}; {len(res.results)} of {len(suite.jobs)} scenario(s) finished, kept in {out} "
                           f"(summary.json, index.html); run the rest with: hil suite {path} --resume {out}"
                           + (f" --cluster {address}" if address else "")) from None
    finally:
        progress.close()
        workers.stopping.set()  # ends the relay
        if cluster is not None:
            cluster.close()
    res = result()
    if not res.interrupted:
        if update_baseline and baseline_path is None:
            raise ValueError("--update-baseline needs --baseline FILE")
        _after_the_night(res, suite, baseline_path if update_baseline else None, nights_dir)
    write_reports(res)
    return res


def _open_suite(path: Path, out: str | Path | None, resume: str | Path | None, started: _dt.datetime,
                interrupt: threading.Event | None) -> tuple[Path, Suite, dict[str, JobResult]]:
    """The output folder, the loaded suite and, resuming, the results kept from the folder's earlier run (of
    jobs this suite still has); a refused suite leaves no folder behind."""
    kept: dict[str, JobResult] = {}
    if resume is not None:
        out = Path(resume)
        was, kept = finished_in(out)  # before load_suite writes variants into it
    if out is None:
        out = Path("runs") / f"suite-{path.stem}-{started.strftime('%Y%m%d-%H%M%S')}"
    read_suite_spec(path)  # a suite that is refused leaves no folder behind
    out = output_folder(Path(out), "--resume" if resume is not None else "--out")
    if resume is not None:
        name = _suite_name(path)  # None: unreadable, and load_suite says why before it writes anything
        if name is not None and was != name:
            raise SuiteError(f"--resume {out}: that folder holds suite {was!r}, not {name!r}")
    suite = load_suite(path, out, interrupt)
    return out, suite, {k: r for k, r in kept.items() if k in {j.id for j in suite.jobs}}


def _after_the_night(res: SuiteResult, suite: Suite, new_baseline: Path | None, nights_dir: Path | None) -> None:
    """A whole night's bookkeeping: the baseline written from it (``new_baseline``), its summary kept in the
    history and the last nights read back for the report."""
    if new_baseline is not None:
        good = {r.id: r.metrics for r in res.results if r.verdict != ERROR}
        keep = tolerances_from(suite.spec.tolerances,
                               load_baseline(new_baseline).tolerances if new_baseline.is_file() else None)
        write_baseline(new_baseline, suite.spec.name, good, keep)
        res.baseline_written = str(new_baseline)
        res.baseline_digest = _digest(new_baseline)
    if nights_dir is not None:
        record_night(write_summary(res), nights_dir, suite.spec.name, res.started_at)
        res.history = load_nights(nights_dir, suite.spec.name)


def _digest(p: Path | None) -> str:
    try:
        return hashlib.sha256(p.read_bytes()).hexdigest()[:16] if p else ""
    except OSError:
        return ""
