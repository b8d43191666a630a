"""Repeated runs of one scenario (``repeat: N``, ``hil run --repeat N``): a pass rate, not one sample.

A realtime run is a sample of the machine's timing, and a seeded fault (drops, noise, bursts) a sample of
its seed: one run says little about how often the scenario passes. ``run_repeated`` makes N runs with
``run_scenario`` and judges them together:

- **seeds**: ``repeat_seeds: derived`` (the default) gives run i the seed ``seed + i`` (i = 0..N-1, the
  scenario's seed or the ``--seed`` override first), so the N runs sample the seeded faults and a rerun
  draws the same N; ``same`` gives every run the scenario's seed. In lockstep only the seed varies a run,
  so ``same`` is a determinism check: every run's log must say the same thing on every channel
  (``harness.log.fingerprint.content_digests``: per channel the messages' sequence numbers and bytes), and a
  difference fails the scenario, naming the channels. Realtime runs of one seed sample the timing alone and
  are not compared.
- **pass rate**: the runs that came to what the scenario expects (``RunResult.passed``), k of N, with the
  95 % Wilson score interval beside it (``wilson_interval``: it stays inside [0, 1] and is honest at k = 0
  or N, where the normal approximation collapses to a point), so a reader sees how much N says: 3 of 3 is
  [0.44, 1], 30 of 30 is [0.89, 1].
- **verdict**: pass when k / N >= ``min_pass_rate`` (default 1.0: every run must pass) and, where checked,
  the runs are identical; ``error`` when the harness failed in any run (its sample is not of the system
  under test).
- **metrics**: each numeric metric's median and range (min..max) over the runs.

The runs are folders of their own inside ``OUT/<name>-x<N>-<stamp>/``, beside ``repeat.json`` (``as_dict``).
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract.criteria import FAILURE
from harness.contract.errors import Interrupted
from harness.contract.scenario import Scenario, load_scenario
from harness.evaluate.verdict import RunVerdict
from harness.log.fingerprint import content_digests
from harness.model.robots import load_robot
from harness.run.runner import RunResult, Say, harness_problems, run_scenario
from harness.run.runner import _run_dir as run_folder

WILSON_Z = 1.959963984540054  # the standard normal's 97.5 % quantile: a two-sided 95 % interval
REPEAT_FILE = "repeat.json"


def wilson_interval(k: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion k / n (n > 0)."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def repeat_seeds(seed: int, n: int, mode: str) -> list[int]:
    """The seeds of N repeats: ``derived``: seed, seed + 1, ...; ``same``: the seed N times."""
    return [seed + i if mode == "derived" else seed for i in range(n)]


def checks_identity(sc: Scenario) -> bool:
    """Whether repeats of ``sc`` must be identical: lockstep on one seed."""
    return sc.clock == "lockstep" and sc.repeat_seeds == "same"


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


def run_repeated(path: str | Path, *, repeat: int | None = None, plant: str | None = None, clock: str | None = None,
                 seed: int | None = None, out: str | Path = "runs", say: Say = lambda s: None,
                 interrupt: threading.Event | None = None, **run_options) -> RepeatResult:
    """N runs of the scenario at ``path`` (N: ``repeat``, else the scenario's ``repeat``), judged together (see the
    module doc); ``run_options`` go to every ``run_scenario``. A scenario that cannot be made raises as
    ``run_scenario`` does, before any run."""
    sc = load_scenario(path, {"plant": plant, "clock": clock, "seed": seed}, robots=load_robot)
    n = repeat or sc.repeat
    if n != sc.repeat:
        sc = sc.model_copy(update={"repeat": n})
    seeds = repeat_seeds(sc.seed, n, sc.repeat_seeds)
    group = run_folder(Path(out), f"{sc.name}-x{n}")
    res = RepeatResult(sc, group, seeds)
    for i, s in enumerate(seeds):
        say(f"repeat {i + 1}/{n}: seed {s}")
        try:
            r = run_scenario(path, plant=plant, clock=clock, seed=s, out=group, say=say, interrupt=interrupt,
                             **run_options)
        except Interrupted:
            if not res.runs:
                raise
            res.stopped = True  # between two runs: what ran is reported, as a suite reports what finished
            break
        res.runs.append(r)
        if r.outcome == vocab.INTERRUPTED:
            break
    res.seeds = seeds[:res.n]
    if checks_identity(sc) and res.outcome != vocab.INTERRUPTED:
        res.digests = [content_digests(r.log_path) for r in res.runs]
    (group / REPEAT_FILE).write_text(json.dumps(res.as_dict(), indent=2, allow_nan=False))
    return res
