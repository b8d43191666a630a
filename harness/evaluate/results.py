"""What a run, its repeats, a suite job and a suite came to: the result types the layers above read.

They sit below ``harness.present`` (which shows them) and ``harness.run`` (which makes them), so the reports
name them without reaching up:

- ``RunResult``: one run, judged from its log (``harness.run.runner.score``); its verdict and whether it
  came to what the scenario expects;
- ``RepeatResult``: N runs of one scenario judged together (``harness.run.repeat``): the pass rate with its
  Wilson interval, the metrics' spread, whether lockstep runs of one seed were identical;
- ``WorkerResult``: what a suite's worker process (``harness.run.worker``) writes of its job, ``R.json``,
  and the executor reads back: one record at both ends (``to_dict`` / ``from_dict``);
- ``JobResult``: a suite job as the suite's reports, baseline and history read it (``summary.json`` rows,
  a Dask task's answer); ``could_not_run`` is the one result of a job that came to no run;
- ``SuiteResult``: the suite's jobs and what the night compared against.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Protocol

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.criteria import FAILURE, SUCCESS
from harness.contract.scenario import Scenario
from harness.evaluate.metrics import Metrics, json_safe
from harness.evaluate.verdict import ERROR, FAIL, PASS, Check, RunVerdict, Verdict, meets, run_verdict

WILSON_Z = 1.959963984540054  # the standard normal's 97.5 % quantile: a two-sided 95 % interval


# ------------------------------------------------------------------ one run, and its repeats


@dataclass
class RunResult:
    scenario: Scenario
    run_dir: Path
    log_path: Path
    outcome: str  # finished | aborted | failed
    metrics: Metrics
    checks: list[Check]
    problems: list[str] = field(default_factory=list)  # processes that crashed, hung or were killed
    events: list[wire.Event] = field(default_factory=list)
    plot_path: Path | None = None

    @property
    def verdict(self) -> RunVerdict:
        """error when the harness failed (harness_problems); else the checks' verdict (run_verdict), a
        FAILURE at best when the run did not finish or the controller misbehaved."""
        if harness_problems(self.problems):
            return "error"
        v = run_verdict(self.checks)
        if self.outcome != vocab.FINISHED or self.problems:
            return FAILURE
        return v

    @property
    def passed(self) -> bool:
        """The run came to what its scenario expects (``expect``: success by default)."""
        return meets(self.scenario.expect, self.verdict)


def harness_problems(problems: list[str]) -> list[str]:
    """The problems that are the harness's, not the controller's under test: everything but the controller
    process crashing, hanging or misbehaving (those begin with its name)."""
    return [p for p in problems if not p.startswith(vocab.CONTROLLER + " ")]


def wilson_interval(k: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion k / n (n > 0)."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class Spread:
    median: float
    low: float
    high: float


@dataclass
class RepeatResult:
    scenario: Scenario  # the first run's settings: repeat, min_pass_rate, seeds mode
    run_dir: Path  # the folder of the runs and repeat.json
    seeds: list[int]
    runs: list[RunResult] = field(default_factory=list)
    digests: list[dict[str, str]] = field(default_factory=list)  # per run, when the identity is checked
    stopped: bool = False  # a signal came between two runs: the rest were not made

    @property
    def n(self) -> int:
        return len(self.runs)

    @property
    def passes(self) -> int:
        return sum(r.passed for r in self.runs)

    @property
    def pass_rate(self) -> float:
        return self.passes / self.n if self.n else 0.0

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.passes, self.n) if self.n else (0.0, 1.0)

    @property
    def outcome(self) -> str:
        """interrupted when a run was stopped, else finished (each run's own outcome is in ``runs``)."""
        stopped = self.stopped or any(r.outcome == vocab.INTERRUPTED for r in self.runs)
        return vocab.INTERRUPTED if stopped else vocab.FINISHED

    @property
    def differing(self) -> list[str]:
        """The channels on which a run said something else than the first (identity checked only)."""
        if len(self.digests) < 2:
            return []
        first = self.digests[0]
        return sorted({c for d in self.digests[1:] for c in set(first) | set(d) if first.get(c) != d.get(c)})

    @property
    def identical(self) -> bool | None:
        """None when not checked (realtime, or derived seeds)."""
        return None if not self.digests else not self.differing

    @property
    def problems(self) -> list[str]:
        out = [f"run {i + 1} (seed {s}): {p}" for i, (r, s) in enumerate(zip(self.runs, self.seeds)) for p in r.problems]
        if self.differing:
            out.append(f"lockstep repeats of one seed differ on {', '.join(self.differing)}: the run is not "
                       "deterministic (a controller or plant drawing from an unseeded source, or reading the clock)")
        return out

    @property
    def verdict(self) -> RunVerdict:
        """error when the harness failed in a run; else, when the repeats pass, the first passing run's verdict,
        and when not, the first missing run's (FAILURE when every run passed but they are not identical)."""
        if any(harness_problems(r.problems) for r in self.runs):
            return "error"
        if self.passed:
            return next(r.verdict for r in self.runs if r.passed)
        return next((r.verdict for r in self.runs if not r.passed), FAILURE)

    @property
    def passed(self) -> bool:
        return (bool(self.runs) and not any(harness_problems(r.problems) for r in self.runs)
                and self.outcome != vocab.INTERRUPTED and self.identical is not False
                and self.pass_rate >= self.scenario.min_pass_rate - 1e-12)

    @property
    def shown(self) -> RunResult:
        """The run a one-run view shows: the first that did not pass, else the first."""
        return next((r for r in self.runs if not r.passed), self.runs[0])

    def spread(self) -> dict[str, Spread]:
        """Each numeric metric's median and range over the runs (non-finite values left out)."""
        keys = dict.fromkeys(k for r in self.runs for k in r.metrics)
        out = {}
        for k in keys:
            vals = [float(v) for r in self.runs if isinstance(v := r.metrics.get(k), (int, float))
                    and not isinstance(v, bool) and math.isfinite(v)]
            if vals:
                out[k] = Spread(float(np.median(vals)), min(vals), max(vals))
        return out

    def medians(self) -> dict:
        """The metrics a one-run report reads (a baseline compares these): each one's median."""
        return {k: s.median for k, s in self.spread().items()}

    def as_dict(self) -> dict:
        lo, hi = self.interval
        return {
            "runs": self.n, "passes": self.passes, "pass_rate": self.pass_rate, "interval": [lo, hi],
            "confidence": 0.95, "min_pass_rate": self.scenario.min_pass_rate, "seeds": self.seeds,
            "repeat_seeds": self.scenario.repeat_seeds, "identical": self.identical, "differing": self.differing,
            "passed": self.passed,
            "verdicts": [r.verdict for r in self.runs], "run_passed": [r.passed for r in self.runs],
            "run_dirs": [str(r.run_dir) for r in self.runs],
            "metrics": {k: {"median": s.median, "min": s.low, "max": s.high} for k, s in self.spread().items()},
            "digests": self.digests,
        }


# ------------------------------------------------------------------ a suite's jobs


@dataclass
class WorkerResult:
    """What a worker writes of its job (``R.json``): the run it made (a repeated job's: the run a one-run
    report shows, with the repeats' verdict, the metrics' medians and ``repeat``), or the refusal its
    scenario expects (outcome ``refused``)."""

    outcome: str
    passed: bool
    verdict: str  # RunVerdict
    expect: str
    run_dir: str | None = None
    log_path: str | None = None
    plot_path: str | None = None
    metrics: dict = field(default_factory=dict)  # JSON-safe (json_safe, or a repeated job's medians)
    checks: list[dict] = field(default_factory=list)  # Check.as_dict
    problems: list[str] = field(default_factory=list)
    error: str = ""  # a refusal's message
    repeat: dict = field(default_factory=dict)  # RepeatResult.as_dict; {} for one run

    @classmethod
    def of_run(cls, r: RunResult) -> WorkerResult:
        return cls(r.outcome, r.passed, r.verdict, r.scenario.expect, run_dir=str(r.run_dir), log_path=str(r.log_path),
                   plot_path=str(r.plot_path) if r.plot_path else None, metrics=json_safe(r.metrics),
                   checks=[c.as_dict() for c in r.checks], problems=list(r.problems))

    @classmethod
    def of_repeats(cls, res: RepeatResult) -> WorkerResult:
        r = res.shown
        return cls(res.outcome, res.passed, res.verdict, res.scenario.expect, run_dir=str(res.run_dir),
                   log_path=str(r.log_path), plot_path=str(r.plot_path) if r.plot_path else None,
                   metrics=res.medians(), checks=[c.as_dict() for c in r.checks], problems=res.problems,
                   repeat=res.as_dict())

    @classmethod
    def refused(cls, why: str) -> WorkerResult:
        """A scenario refused before it ran, as its ``expect: error`` asks."""
        return cls(vocab.REFUSED, True, ERROR, ERROR, error=why, problems=[f"refused as expected: {why}"])

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> WorkerResult:
        """From ``to_dict`` (a worker's R.json); keys this version does not know are left out."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


class JobLike(Protocol):
    """What a result needs of its job (harness.run.suite.Job)."""

    id: str
    scenario_path: Path
    overrides: dict
    axes: dict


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
    expect: str = SUCCESS  # what the scenario expects the run to come to
    attempts: int = 1  # times the job was started: 2 when a worker died running it and another ran it again
    worker: str = ""  # where it ran: "local", or the name of the Dask worker
    axes: dict = field(default_factory=dict)  # a matrix variant's labels by axis (Job.axes)
    repeat: dict = field(default_factory=dict)  # repeated runs: RepeatResult.as_dict; {} for one run
    scenario_digest: str = ""  # of the scenario file and the entry's overrides: the history tells a flip from a change
    baseline_entry_digest: str = ""  # of the baseline's entry for this job ("" without one)

    @classmethod
    def could_not_run(cls, job: JobLike, **fields) -> JobResult:
        """The result of a job that came to no run (refused, its worker died, a task that raised): ``error``
        and the run's verdict, until ``fields`` say otherwise."""
        return cls(job.id, ERROR, 0.0, str(job.scenario_path), dict(job.overrides), axes=dict(job.axes),
                   **{"run_verdict": ERROR, **fields})

    @classmethod
    def of_worker(cls, job: JobLike, w: WorkerResult, wall_s: float, **fields) -> JobResult:
        """The result of a job its worker ran to the end (passed or not)."""
        verdict = PASS if w.passed else ERROR if w.verdict == ERROR else FAIL
        return cls(job.id, verdict, wall_s, str(job.scenario_path), dict(job.overrides), outcome=w.outcome,
                   run_dir=w.run_dir, log_path=w.log_path, plot_path=w.plot_path, metrics=w.metrics, checks=w.checks,
                   problems=w.problems, error=w.error if verdict == ERROR else "", run_verdict=w.verdict,
                   expect=w.expect, axes=dict(job.axes), repeat=w.repeat, **fields)

    @classmethod
    def from_dict(cls, d: dict) -> JobResult:
        """From ``asdict`` (summary.json, a Dask task's answer); keys this version does not know are left out."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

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
    cluster: str | None = None  # the Dask scheduler's address; None: local worker processes
    lost: str = ""  # why the suite ended before every job finished (the scheduler went away)
    resumed_from: str | None = None  # the output folder whose finished jobs this run kept (--resume)
    baseline_digest: str = ""  # of the baseline compared with (or written): the history marks where it changed
    history: list[dict] = field(default_factory=list)  # the last nights' summaries, oldest first, tonight last

    @property
    def passed(self) -> bool:
        return not self.interrupted and not self.lost and all(r.ok for r in self.results)

    def counts(self) -> dict[str, int]:
        return {"total": len(self.results), "passed": sum(r.ok for r in self.results),
                "failed": sum(r.verdict == FAIL for r in self.results),
                "errors": sum(r.verdict == ERROR for r in self.results),
                "regressed": sum(bool(r.regressions) for r in self.results)}
