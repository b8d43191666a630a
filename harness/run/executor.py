"""Running a suite: jobs in parallel worker processes, live progress, regressions, reports.

Each job is ``python -m harness.run.worker`` (its own process; each run it
makes uses a fresh namespace and ports, so jobs never meet). A worker that
exits non-zero, dies or outlives its time budget marks its job ``error`` with
the tail of its stderr; the other jobs go on.
"""

from __future__ import annotations

import datetime as _dt
import json
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from harness.contract import vocabulary as vocab
from harness.contract.scenario import declared_expectation
from harness.evaluate.baseline import Baseline, compare, load_baseline, tolerances_from, write_baseline
from harness.evaluate.verdict import ERROR, FAIL, PASS, Verdict
from harness.present.suite_report import write_reports
from harness.run.processes import tail
from harness.run.suite import Job, load_suite

STDERR_TAIL = 40


@dataclass
class JobResult:
    id: str
    verdict: Verdict  # pass | fail | error (could not run)
    wall_s: float
    scenario_path: str
    overrides: dict = field(default_factory=dict)
    outcome: str = ""
    run_dir: str | None = None
    log_path: str | None = None
    plot_path: str | None = None
    metrics: dict = field(default_factory=dict)
    checks: list[dict] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    error: str = ""  # why the job could not run (stderr tail, exit code)
    regressions: list[dict] = field(default_factory=list)
    baseline: str = "none"  # compared | new (no baseline entry) | none (no baseline given)
    run_verdict: str = ""  # success | acceptable | failure | error (harness.evaluate.verdict.RunVerdict)
    expect: str = "success"  # what the scenario expects the run to come to

    @property
    def failed_checks(self) -> list[dict]:
        return [c for c in self.checks if not c["passed"]]

    @property
    def ok(self) -> bool:
        return self.verdict == PASS and not self.regressions


@dataclass
class SuiteResult:
    name: str
    out: Path
    results: list[JobResult]
    wall_s: float
    jobs: int
    baseline_path: str | None = None
    baseline_written: str | None = None
    started_at: str = ""
    interrupted: bool = False  # stopped by a signal: the results are what finished
    not_run: int = 0  # jobs the stop came before

    @property
    def passed(self) -> bool:
        return not self.interrupted and all(r.ok for r in self.results)

    def counts(self) -> dict[str, int]:
        return {"total": len(self.results), "passed": sum(r.ok for r in self.results),
                "failed": sum(r.verdict == FAIL for r in self.results),
                "errors": sum(r.verdict == ERROR for r in self.results),
                "regressed": sum(bool(r.regressions) for r in self.results)}


def job_budget_s(job: Job) -> float:
    """Wall time a job may take before it is killed: the runner's own budget plus start-up slack."""
    return job.duration_s * (1.0 if job.clock == "realtime" else 5.0) + 180.0


class Workers:
    """The worker processes running now, so that a stop request reaches every one of them."""

    def __init__(self) -> None:
        self._live: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self.stopping = threading.Event()

    def start(self, cmd: list[str], stderr) -> subprocess.Popen | None:
        with self._lock:
            if self.stopping.is_set():
                return None
            p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, start_new_session=True)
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


def run_job(job: Job, out: Path, workers: Workers | None = None) -> JobResult:
    workers = workers or Workers()
    t0 = time.monotonic()
    base = JobResult(job.id, ERROR, 0.0, str(job.scenario_path), dict(job.overrides), run_verdict=ERROR,
                     expect=declared_expectation(job.scenario_path))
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
    cmd = [sys.executable, "-m", "harness.run.worker", "--scenario", str(job.scenario_path), "--out", str(out / "runs"),
           "--result", str(result_path)]
    for k, v in job.overrides.items():
        cmd += [f"--{k}", str(v)]
    with open(log, "wb") as err:
        p = workers.start(cmd, err)
        if p is None:
            base.error = "not run: the suite was stopped first"
            return base
        try:
            rc = p.wait(job_budget_s(job))
        except subprocess.TimeoutExpired:
            p.kill()  # its runner's liveliness token goes with it: the plant and controller stop too
            p.wait()
            rc = None
        finally:
            workers.done(p)
    base.wall_s = time.monotonic() - t0
    if rc not in (0, 128 + signal.SIGTERM, 128 + signal.SIGINT) or not result_path.is_file():
        why = "killed after exceeding its time budget" if rc is None else (
            f"worker died by signal {-rc}" if rc < 0 else f"worker exited with code {rc}")
        base.error = f"{why}\n{tail(log, STDERR_TAIL)}".strip()
        return base
    doc = json.loads(result_path.read_text())
    if doc["outcome"] == vocab.INTERRUPTED:
        base.error = "interrupted: the suite was stopped while this scenario ran (its log is sealed as interrupted)"
        base.run_dir, base.log_path, base.outcome = doc["run_dir"], doc["log_path"], doc["outcome"]
        return base
    verdict = PASS if doc["passed"] else ERROR if doc["verdict"] == "error" else FAIL
    return JobResult(job.id, verdict, base.wall_s, str(job.scenario_path), dict(job.overrides),
                     doc["outcome"], doc["run_dir"], doc["log_path"], doc["plot_path"], doc["metrics"], doc["checks"],
                     doc["problems"], doc.get("error", "") if verdict == ERROR else "", run_verdict=doc["verdict"],
                     expect=doc["expect"])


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
            what = r.verdict.upper() + (" +REGRESSED" if r.regressions else "")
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


def run_suite(path: str | Path, *, jobs: int = 2, out: str | Path | None = None, baseline: str | Path | None = None,
              update_baseline: bool = False, say: Callable[[str], None] = lambda s: None,
              live: bool | None = None, interrupt: threading.Event | None = None) -> SuiteResult:
    """Every job of the suite, ``jobs`` at a time; the report for all that ran. ``interrupt`` (set on SIGINT or
    SIGTERM) stops the workers in order, starts no more jobs, and reports what finished."""
    started = _dt.datetime.now()
    path = Path(path)
    if out is None:
        out = Path("runs") / f"suite-{path.stem}-{started.strftime('%Y%m%d-%H%M%S')}"
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    suite = load_suite(path, out)
    jobs = max(1, min(jobs, len(suite.jobs)))
    live = sys.stderr.isatty() if live is None else live
    say(f"suite {suite.spec.name}: {len(suite.jobs)} scenario(s), {jobs} at a time, output {out}")
    progress = Progress(len(suite.jobs), jobs, say, live)
    t0 = time.monotonic()
    by_id: dict[str, JobResult] = {}
    baseline_path = Path(baseline) if baseline else None
    compare_to = baseline_path if (baseline_path and not update_baseline) else None
    base_obj = load_baseline(compare_to) if compare_to else None  # a bad baseline file fails before any run
    tol = tolerances_from(suite.spec.tolerances, base_obj.tolerances) if base_obj else {}
    workers = Workers()
    relay = threading.Thread(target=_relay_stop, args=(interrupt, workers), daemon=True) if interrupt else None
    if relay is not None:
        relay.start()
    try:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(run_job, j, out, workers): j for j in suite.jobs}
            for fut in as_completed(futures):
                j = futures[fut]
                try:
                    r = fut.result()
                except Exception as exc:  # a bug in the suite runner itself: still report the job
                    r = JobResult(j.id, ERROR, 0.0, str(j.scenario_path), dict(j.overrides), error=f"{type(exc).__name__}: {exc}")
                if r.error.startswith("not run"):
                    continue
                if base_obj is not None:
                    _attach_regressions(r, base_obj, tol)
                by_id[r.id] = r
                progress.finished(r)
    finally:
        progress.close()
        workers.stopping.set()  # ends the relay
    results = [by_id[j.id] for j in suite.jobs if j.id in by_id]
    stopped = bool(interrupt is not None and interrupt.is_set())
    res = SuiteResult(suite.spec.name, out, results, time.monotonic() - t0, jobs,
                      str(baseline_path) if baseline_path else None, started_at=started.isoformat(timespec="seconds"),
                      interrupted=stopped, not_run=len(suite.jobs) - len(results))
    if update_baseline and not stopped:
        if baseline_path is None:
            raise ValueError("--update-baseline needs --baseline FILE")
        good = {r.id: r.metrics for r in results if r.verdict != ERROR}
        keep = tolerances_from(suite.spec.tolerances,
                               load_baseline(baseline_path).tolerances if baseline_path.is_file() else None)
        write_baseline(baseline_path, suite.spec.name, good, keep)
        res.baseline_written = str(baseline_path)
    write_reports(res)
    return res
