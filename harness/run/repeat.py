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
  95 % Wilson score interval beside it (``harness.evaluate.results.wilson_interval``: it stays inside [0, 1]
  and is honest at k = 0 or N, where the normal approximation collapses to a point), so a reader sees how
  much N says: 3 of 3 is [0.44, 1], 30 of 30 is [0.89, 1].
- **verdict**: pass when k / N >= ``min_pass_rate`` (default 1.0: every run must pass) and, where checked,
  the runs are identical; ``error`` when the harness failed in any run (its sample is not of the system
  under test).
- **metrics**: each numeric metric's median and range (min..max) over the runs.

The runs are folders of their own inside ``OUT/<name>-x<N>-<stamp>/``, beside ``repeat.json`` (``RepeatResult.as_dict``, harness.evaluate.results).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from harness.contract import vocabulary as vocab
from harness.contract.errors import Interrupted
from harness.contract.scenario import Scenario, load_scenario
from harness.contract.vocabulary import Clock
from harness.evaluate.results import RepeatResult
from harness.log.fingerprint import content_digests
from harness.model.robots import load_robot
from harness.run.runner import Say, run_scenario
from harness.run.runner import _run_dir as run_folder

REPEAT_FILE = "repeat.json"


def repeat_seeds(seed: int, n: int, mode: str) -> list[int]:
    """The seeds of N repeats: ``derived``: seed, seed + 1, ...; ``same``: the seed N times."""
    return [seed + i if mode == "derived" else seed for i in range(n)]


def checks_identity(sc: Scenario) -> bool:
    """Whether repeats of ``sc`` must be identical: lockstep on one seed."""
    return sc.clock == Clock.LOCKSTEP and sc.repeat_seeds == "same"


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
