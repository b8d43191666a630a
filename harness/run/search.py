"""``hil search``: hypothesis looks, within bounds on some of a scenario's fields, for a run that fails, and
shrinks what it finds to the smallest failing scenario, written out as a file for the nightly suite.

Each point hypothesis asks for is a real run (``run_scenario``) of the scenario with those fields set, in its
own folder ``OUT/NNN-<name>/``; a point asked for again is answered from a cache, not rerun (lockstep runs are
deterministic). The budget is the number of points evaluated, generation and shrinking together: once it is
spent, every new point counts as passing, so hypothesis ends with the smallest failure it has seen.

RANGE, in ``--vary FIELD=RANGE`` (FIELD a dotted path, as in a suite's sweep):

- ``LOW:HIGH``: floats in [LOW, HIGH], or integers when both ends are written as integers (``seed=0:100``);
- ``A,B,C``: one of these values, each read as YAML (``1`` an int, ``true`` a bool, ``koopman_mpc`` a string).

What shrinking gives (hypothesis 6.170's own shrinker, not a bisection of ours): floats go toward 0, or to the
bound nearest 0, preferring whole numbers, so a threshold between 30 and 31 ends at 31.0; the precision is one
unit of the field, and a range narrower than a unit shrinks coarsely (to "simple" floats such as 0.5), so
scale it (ms rather than s). Integers go toward 0 or the bound nearest it; choices toward the first listed.
Several fields shrink together, each toward its simplest value.

What counts as failing is ``failed(result)``: one function, so a richer verdict can be switched in there. A
point that cannot be made (it does not validate, or prepare refuses it as infeasible) ends the search as an
error (exit 2, ``SearchError`` naming the point and why): counted as passing it would steer hypothesis away
from it and end in "none found", which is not what was learnt. The base scenario must validate before any run.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import random
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal

import yaml
from pydantic import Field

from harness.contract import vocabulary as vocab
from harness.contract.criteria import FAILURE
from harness.contract.errors import HilError, Interrupted, ScenarioError, SearchError
from harness.contract.scenario import load_scenario
from harness.contract.strict import Strict
from harness.evaluate.metrics import json_safe
from harness.model.robots import load_robot
from harness.run.runner import RunResult, run_scenario
from harness.run.suite import (
    label_of,
    missing_field,
    point_name,
    read_scenario_data,
    scenario_fields,
    set_field,
    value_text,
)

FAIL, PASS, ERROR = "fail", "pass", "error"
KEY_METRIC = "ee_rmse_m"


def failed(result: RunResult) -> bool:
    """What the search looks for: the system under test failing (a check or criterion that must hold did
    not, or the controller crashed); a harness error is not a finding (RunResult.verdict)."""
    return result.verdict == FAILURE


class Vary(Strict):
    """One ``--vary FIELD=RANGE``: a float or int interval, or a choice."""

    field: str = Field(..., min_length=1)
    kind: Literal["float", "int", "choice"]
    low: float | int | None = None
    high: float | int | None = None
    choices: list[Any] = []
    text: str = ""

    def strategy(self):
        from hypothesis import strategies as st

        if self.kind == "choice":
            return st.sampled_from(self.choices)
        if self.kind == "int":
            return st.integers(int(self.low), int(self.high))
        return st.floats(float(self.low), float(self.high), allow_nan=False, allow_infinity=False)


def _number(text: str) -> int | float | None:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def parse_vary(text: str) -> Vary:
    """``FIELD=LOW:HIGH`` or ``FIELD=A,B,...``; a SearchError names the flag and what is wrong with it."""
    flag = f"--vary {text!r}"
    name, eq, spec = text.partition("=")
    name, spec = name.strip(), spec.strip()
    if not eq or not name or not spec:
        raise SearchError(f"{flag}: expected FIELD=LOW:HIGH or FIELD=A,B,... (e.g. jitter.command_latency.constant_ms=0:40)")
    if ":" in spec:
        lo_s, _, hi_s = spec.partition(":")
        lo, hi = _number(lo_s.strip()), _number(hi_s.strip())
        if lo is None or hi is None:
            raise SearchError(f"{flag}: LOW:HIGH needs two finite numbers, got {lo_s.strip()!r} and {hi_s.strip()!r}")
        if hi < lo:
            raise SearchError(f"{flag}: HIGH {hi} is below LOW {lo}")
        kind = "int" if isinstance(lo, int) and isinstance(hi, int) else "float"
        return Vary(field=name, kind=kind, low=lo, high=hi, text=text)
    if "," in spec:
        items = [s.strip() for s in spec.split(",")]
        if not all(items):
            raise SearchError(f"{flag}: an empty value in the choice {spec!r}")
        try:
            return Vary(field=name, kind="choice", choices=[yaml.safe_load(s) for s in items], text=text)
        except yaml.YAMLError as exc:
            raise SearchError(f"{flag}: a value of the choice is not YAML: {exc}") from None
    raise SearchError(f"{flag}: {spec!r} is neither LOW:HIGH (an interval) nor A,B,... (a choice)")


@dataclass
class Point:
    """One evaluated point and what its run gave."""

    n: int
    values: dict[str, Any]
    name: str
    verdict: str  # fail | pass | error (did not validate: never a finding)
    scenario_path: str
    run_dir: str | None = None
    metrics: dict = field(default_factory=dict)
    why: str = ""  # the first failed check, or why the point could not be run
    wall_s: float = 0.0


@dataclass
class SearchResult:
    scenario: str
    out: Path
    varies: list[Vary]
    budget: int
    seed: int
    points: list[Point]
    worst: Point | None = None  # the smallest failing point hypothesis ended with
    first_failure: Point | None = None
    worst_path: Path | None = None
    wall_s: float = 0.0
    interrupted: bool = False

    @property
    def found(self) -> bool:
        return self.worst is not None


def _describe(values: dict[str, Any]) -> str:
    return " ".join(f"{k}={v!r}" if isinstance(v, str) else f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in values.items())


def _key_metric(m: dict) -> str:
    v = m.get(KEY_METRIC)
    return f"ee_rmse {v * 1000:.3f} mm" if isinstance(v, (int, float)) and math.isfinite(v) else "ee_rmse -"


class _Evaluator:
    """The condition hypothesis calls: a cache by point, the budget, and the stop on a signal or a harness error."""

    def __init__(self, base: dict, base_name: str, varies: list[Vary], labels: list[str], budget: int, out: Path,
                 say: Callable[[str], None], interrupt: threading.Event | None) -> None:
        self.base, self.base_name, self.varies, self.labels = base, base_name, varies, labels
        self.budget, self.out, self.say, self.interrupt = budget, out, say, interrupt
        self.cache: dict[tuple, Point] = {}
        self.points: list[Point] = []
        self.first_failure: Point | None = None
        self.stopped: BaseException | None = None  # a harness error or a signal: no more runs
        self.interrupted = False

    def key(self, values: dict[str, Any]) -> tuple:
        return tuple((v.field, type(values[v.field]).__name__, repr(values[v.field])) for v in self.varies)

    def __call__(self, values: dict[str, Any]) -> bool:
        values = {v.field: values[v.field] for v in self.varies}  # printed and named in the order of --vary
        key = self.key(values)
        if key in self.cache:
            return self.cache[key].verdict == FAIL
        if len(self.points) >= self.budget or self.stopped is not None or self.interrupted:
            return False  # spent: hypothesis keeps the smallest failure it has already seen
        p = self._run(len(self.points) + 1, values)
        if p is None:
            return False
        self.cache[key] = p
        self.points.append(p)
        if p.verdict == ERROR:
            self.say(f"[{p.n}/{self.budget}] {_describe(values)}: ERROR - {p.why[:140]}")
            return False
        if p.verdict == FAIL and self.first_failure is None:
            self.first_failure = p
        what = f"{p.verdict.upper():5} {_key_metric(p.metrics)}" if p.verdict != ERROR else "ERROR"
        self.say(f"[{p.n}/{self.budget}] {_describe(values)}: {what} ({p.wall_s:.1f} s)"
                 + (f" - {p.why[:140]}" if p.why else ""))
        return p.verdict == FAIL

    def _run(self, n: int, values: dict[str, Any]) -> Point | None:
        data = self.base
        for v in self.varies:
            data = set_field(data, v.field, values[v.field])
        name = point_name(self.base_name, [(lab, value_text(values[v.field], 0)) for v, lab in zip(self.varies, self.labels)])
        folder = self.out / f"{n:03d}-{name}"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}.yaml"
        path.write_text(yaml.safe_dump({**data, "name": name}, sort_keys=False))
        t0 = time.monotonic()
        try:
            res = run_scenario(path, out=folder, interrupt=self.interrupt)
        except ScenarioError as exc:  # the point is not a scenario (or not a feasible one): the search cannot go on
            why = str(exc).splitlines()[-1].strip()
            self.stopped = SearchError(f"point {n} ({_describe(values)}) cannot be made: {why}; keep --vary within "
                                       "values that make a valid scenario")
            return Point(n, dict(values), name, ERROR, str(path), why=why, wall_s=time.monotonic() - t0)
        except Interrupted:  # a signal between two runs: stop, and report what was found so far
            self.interrupted = True
            return None
        except HilError as exc:  # a run that could not be made: stop searching, and say why
            self.stopped = exc
            return None
        if res.outcome == vocab.INTERRUPTED:
            self.interrupted = True
            return None
        bad = next((c for c in res.checks if not c.passed), None)
        why = bad.line().strip() if bad is not None else ("; ".join(res.problems) if res.problems else "")
        return Point(n, dict(values), name, FAIL if failed(res) else PASS, str(path), str(res.run_dir),
                     json_safe(res.metrics), why if failed(res) else "", time.monotonic() - t0)


def _header(res: SearchResult, worst: Point, command: str) -> str:
    first = res.first_failure
    lines = [
        f"Found by hil search on {_dt.datetime.now().isoformat(timespec='seconds')}: the smallest failing point",
        ("seen before a signal stopped the search" if res.interrupted else "hypothesis shrank to")
        + f", in {len(res.points)} run(s) of a budget of {res.budget} (hypothesis seed {res.seed}),",
        f"varying {'; '.join(v.text for v in res.varies)} in {res.scenario}.",
        f"Point: {_describe(worst.values)}; first failing point found: {_describe(first.values) if first else '-'}.",
        f"It failed: {worst.why}",
        f"Its run: {worst.run_dir}",
        f"Command: {command}",
        "hil run this file: it fails (exit 1). Relative files of the original are absolute here.",
    ]
    return "".join(f"# {line}\n" for line in lines)


def search(scenario: str | Path, varies: list[str], *, budget: int = 20, out: str | Path | None = None, seed: int = 0,
           say: Callable[[str], None] = lambda s: None, interrupt: threading.Event | None = None,
           command: str = "") -> SearchResult:
    """Look for a failing run within ``varies`` (``FIELD=RANGE`` texts) in at most ``budget`` runs; write the
    smallest failing scenario to ``OUT/<name>-worst.yaml`` and every point to ``OUT/search.json``."""
    from hypothesis import HealthCheck, Phase, Verbosity, find, settings
    from hypothesis.errors import NoSuchExample

    if budget < 1:
        raise SearchError(f"--budget {budget}: at least one run")
    if not varies:
        raise SearchError("--vary: give at least one FIELD=RANGE to search over")
    scenario = Path(scenario)
    if not scenario.is_file():
        raise SearchError(f"{scenario}: no such scenario file")
    parsed = [parse_vary(v) for v in varies]
    try:
        load_scenario(scenario, robots=load_robot)  # a base that is no scenario would make every point an error
    except ScenarioError as exc:
        raise SearchError(f"{exc}") from None
    base = read_scenario_data(scenario, str(scenario))
    fields = scenario_fields(base, scenario)
    for v in parsed:
        why = missing_field(fields, v.field)
        if why:
            raise SearchError(f"--vary {v.text!r}: {v.field!r} is not a field of {scenario.name}: {why}")
    if len({v.field for v in parsed}) < len(parsed):
        raise SearchError("--vary: a field is given twice")
    labels = [label_of(v.field) for v in parsed]
    labels = [lab if labels.count(lab) == 1 else v.field for v, lab in zip(parsed, labels)]
    base_name = str(base.get("name", scenario.stem))
    if out is None:
        out = Path("runs") / f"search-{base_name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say(f"search {base_name}: {'; '.join(v.text for v in parsed)}, budget {budget} run(s), hypothesis seed {seed}, "
        f"output {out}")
    ev = _Evaluator(base, base_name, parsed, labels, budget, out, say, interrupt)
    from hypothesis import strategies as st

    strategy = st.fixed_dictionaries({v.field: v.strategy() for v in parsed})
    t0 = time.monotonic()
    conf = settings(max_examples=budget, database=None, deadline=None, phases=(Phase.generate, Phase.shrink),
                    suppress_health_check=list(HealthCheck), verbosity=Verbosity.quiet)
    try:
        found = find(strategy, ev, settings=conf, random=random.Random(seed))
    except NoSuchExample:
        found = None
    if ev.stopped is not None:
        found = None  # no worst file of a search that could not be finished; search.json keeps every point
    res = SearchResult(str(scenario), out, parsed, budget, seed, ev.points, first_failure=ev.first_failure,
                       wall_s=time.monotonic() - t0, interrupted=ev.interrupted)
    if found is not None:
        res.worst = ev.cache[ev.key(found)]
        data = yaml.safe_load(Path(res.worst.scenario_path).read_text())
        res.worst_path = out / f"{base_name}-worst.yaml"
        res.worst_path.write_text(_header(res, res.worst, command) + yaml.safe_dump(data, sort_keys=False))
    (out / "search.json").write_text(json.dumps({
        "scenario": res.scenario, "vary": [v.text for v in parsed], "budget": budget, "seed": seed,
        "runs": len(res.points), "wall_s": res.wall_s, "interrupted": res.interrupted,
        "worst": asdict(res.worst) if res.worst else None, "worst_path": str(res.worst_path) if res.worst_path else None,
        "first_failure": asdict(res.first_failure) if res.first_failure else None,
        "points": [asdict(p) for p in res.points],
        "stopped": str(ev.stopped) if ev.stopped is not None else None}, indent=2, default=str))
    if ev.stopped is not None:
        raise ev.stopped
    return res
