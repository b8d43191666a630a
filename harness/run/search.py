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

``jobs`` / ``cluster``: the points run as suite jobs, several at once (the executor's worker slots, warm; or a
ClusterRun's Dask workers), in ``OUT/NNN-<name>/runs/``, and the search is the serial one point for point: see
``_Search``. Runs made ahead that the search then did not ask for are listed under ``speculative``; they do not
count against the budget, which stays the serial search's.

What counts as failing is ``failed(verdict)``: one function, so a richer verdict can be switched in there. A
point that cannot be made (it does not validate, or prepare refuses it as infeasible) ends the search as an
error (exit 2, ``SearchError`` naming the point and why): counted as passing it would steer hypothesis away
from it and end in "none found", which is not what was learnt. The base scenario must validate before any run.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import random
import threading
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Literal

import yaml
from pydantic import Field

from harness.contract import vocabulary as vocab
from harness.contract.criteria import FAILURE
from harness.contract.errors import HilError, Interrupted, RunError, ScenarioError, SearchError
from harness.contract.scenario import load_scenario
from harness.contract.strict import Strict
from harness.evaluate.metrics import json_safe
from harness.evaluate.verdict import ERROR, FAIL, PASS
from harness.model.robots import load_robot
from harness.evaluate.results import JobResult
from harness.run.executor import Engine, ServingWorker, Workers, run_job
from harness.run.runner import prepare, run_scenario
from harness.run.suite import (
    Job,
    label_of,
    missing_field,
    point_name,
    read_scenario_data,
    scenario_fields,
    set_field,
    value_text,
)


KEY_METRIC = "ee_rmse_m"


def failed(verdict: str) -> bool:
    """What the search looks for, from a run's verdict (RunResult.verdict, a JobResult's run_verdict): the
    system under test failing (a check or criterion that must hold did not, or the controller crashed); a
    harness error is not a finding."""
    return verdict == FAILURE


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
    run: int = 0  # the order its run started in, its folder's NNN: n itself unless runs went in parallel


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
    speculative: list[Point] = field(default_factory=list)  # run at the same time, then not asked for
    jobs: int = 1  # points run at once
    cluster: str | None = None  # the Dask scheduler's address they ran on

    @property
    def found(self) -> bool:
        return self.worst is not None


def _describe(values: dict[str, Any]) -> str:
    return " ".join(f"{k}={v!r}" if isinstance(v, str) else f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in values.items())


def _key_metric(m: dict) -> str:
    v = m.get(KEY_METRIC)
    return f"ee_rmse {v * 1000:.3f} mm" if isinstance(v, (int, float)) and math.isfinite(v) else "ee_rmse -"


Outcome = Point | HilError | None  # a run's answer: its point, the harness error that stopped it, None: interrupted


class _Stop(BaseException):
    """Ends a replay once it has asked for as many points without an answer as there are slots to run them:
    a BaseException, so hypothesis passes it through instead of counting it as a failing example."""


@dataclass
class _Replay:
    """What one replay of the search from its start asked for and came to."""

    asked: list[tuple]  # the distinct points counted against the budget, in the order hypothesis asked
    unknown: list[tuple[tuple, dict]]  # points asked without an answer yet (each answered with a guess), in order
    found: dict | None = None
    stopped: BaseException | None = None  # a point that cannot be made, or a run that could not be made
    interrupted: bool = False


class _Search:
    """hypothesis's search replayed from its start against the answers known so far.

    For the same seed and the same answers hypothesis asks for the same points in the same order (_same_search),
    so a replay that finds every answer it needs is the search a serial run makes, point for point. One that
    meets points not run yet answers each with a guess (the verdict of the nearest point run) and goes on, up
    to ``lookahead`` of them: those are the points to run next, the first surely asked for, the others asked
    for if the guesses before them hold. A wrong guess costs a run nobody asks for (kept as speculative); the
    search itself never depends on a guess, only on which points run at once."""

    def __init__(self, strategy, conf, seed: int, varies: list[Vary], budget: int) -> None:
        self.strategy, self.conf, self.seed, self.varies, self.budget = strategy, conf, seed, varies, budget
        self.results: dict[tuple, Point | HilError] = {}

    def key(self, values: dict[str, Any]) -> tuple:
        return tuple((v.field, type(values[v.field]).__name__, repr(values[v.field])) for v in self.varies)

    def replay(self, lookahead: int, interrupted: bool = False) -> _Replay:
        """``interrupted``: no more runs; a point without an answer ends the search as a signal does a serial one."""
        from hypothesis import find
        from hypothesis.errors import NoSuchExample

        rp = _Replay([], [])
        answers: dict[tuple, bool] = {}

        def answer(values: dict[str, Any]) -> bool:
            values = {v.field: values[v.field] for v in self.varies}
            key = self.key(values)
            if key in answers:
                return answers[key]
            if len(rp.asked) >= self.budget or rp.stopped is not None or rp.interrupted:
                return False  # spent: hypothesis keeps the smallest failure it has already seen
            r = self.results.get(key)
            if r is None:
                if interrupted:
                    rp.interrupted = True
                    return False
                rp.unknown.append((key, values))
                if len(rp.unknown) >= lookahead:
                    raise _Stop
                r = self._guess(values)
            elif isinstance(r, HilError):  # a run that could not be made: stop searching, and say why
                rp.stopped = r
                return False
            rp.asked.append(key)
            if isinstance(r, Point) and r.verdict == ERROR:  # the point is not a scenario: the search cannot go on
                rp.stopped = SearchError(f"point {len(rp.asked)} ({_describe(values)}) cannot be made: {r.why}; keep "
                                         "--vary within values that make a valid scenario")
            answers[key] = r.verdict == FAIL if isinstance(r, Point) else bool(r)
            return answers[key]

        try:
            rp.found = find(self.strategy, answer, settings=self.conf, random=random.Random(self.seed))
        except NoSuchExample:
            pass
        except _Stop:
            pass
        return rp

    def _guess(self, values: dict[str, Any]) -> bool:
        """Whether ``values`` fails, going by the nearest point run (in units of each range); pass when none is."""
        best, fails = math.inf, False
        for p in self.results.values():
            if not isinstance(p, Point) or p.verdict == ERROR:
                continue
            d = sum(_distance(v, values[v.field], p.values[v.field]) for v in self.varies)
            if d < best:
                best, fails = d, p.verdict == FAIL
        return fails


def _distance(v: Vary, a: Any, b: Any) -> float:
    if v.kind == "choice":
        return 0.0 if a == b else 1.0
    return abs(float(a) - float(b)) / max(float(v.high) - float(v.low), 1e-12)


@contextlib.contextmanager
def _same_search() -> Iterator[None]:
    """What makes hypothesis ask for the same points for the same seed and answers, in whichever process and
    however long the runs take: no values drawn from the literals of the local modules imported so far
    (hypothesis harvests them, and a run in this process imports more), and no shrink cut short by its clock
    (five minutes; the budget bounds the shrink). Both are module globals of hypothesis 6.170's engine."""
    from hypothesis.internal.conjecture import engine, providers

    saved = providers._get_local_constants, engine.MAX_SHRINKING_SECONDS
    empty = providers.Constants()
    providers._get_local_constants = lambda: empty
    providers.CONSTANTS_CACHE.cache.clear()
    engine.MAX_SHRINKING_SECONDS = math.inf
    try:
        yield
    finally:
        providers._get_local_constants, engine.MAX_SHRINKING_SECONDS = saved
        providers.CONSTANTS_CACHE.cache.clear()


class _Points:
    """The scenario file of each point run, in ``OUT/NNN-<name>/`` (NNN: the order the runs started)."""

    def __init__(self, base: dict, base_name: str, varies: list[Vary], labels: list[str], out: Path) -> None:
        self.base, self.base_name, self.varies, self.labels, self.out = base, base_name, varies, labels, out
        self.made = 0
        self.folders: dict[int, Path] = {}

    def make(self, values: dict[str, Any]) -> tuple[int, str, Path]:
        data = self.base
        for v in self.varies:
            data = set_field(data, v.field, values[v.field])
        name = point_name(self.base_name, [(lab, value_text(values[v.field], 0)) for v, lab in zip(self.varies, self.labels)])
        self.made += 1
        folder = self.out / f"{self.made:03d}-{name}"
        folder.mkdir(parents=True, exist_ok=True)
        self.folders[self.made] = folder
        path = folder / f"{name}.yaml"
        path.write_text(yaml.safe_dump({**data, "name": name}, sort_keys=False))
        return self.made, name, path


def _why(checks: list[dict], problems: list[str]) -> str:
    bad = next((c for c in checks if not c["passed"]), None)
    return bad["message"].strip() if bad is not None else "; ".join(problems)


def _in_process(n: int, values: dict[str, Any], name: str, path: Path, interrupt: threading.Event | None) -> Outcome:
    """One point with ``run_scenario`` in this process (cold processes, as ``hil run``)."""
    t0 = time.monotonic()
    try:
        res = run_scenario(path, out=path.parent, interrupt=interrupt)
    except ScenarioError as exc:
        return Point(n, dict(values), name, ERROR, str(path), why=str(exc).splitlines()[-1].strip(),
                     wall_s=time.monotonic() - t0, run=n)
    except Interrupted:  # a signal between two runs: stop, and report what was found so far
        return None
    except HilError as exc:
        return exc
    if res.outcome == vocab.INTERRUPTED:
        return None
    bad = failed(res.verdict)
    return Point(n, dict(values), name, FAIL if bad else PASS, str(path), str(res.run_dir), json_safe(res.metrics),
                 _why([c.as_dict() for c in res.checks], res.problems) if bad else "", time.monotonic() - t0, run=n)


def _from_job(n: int, values: dict[str, Any], name: str, path: Path, r: JobResult, wall_s: float) -> Outcome:
    """A point's outcome from the executor's JobResult (a local worker slot's or a Dask worker's)."""
    if r.outcome == vocab.INTERRUPTED or r.error.startswith("not run"):
        return None
    if r.run_dir is None:  # the worker could not make the run: what it said last
        return RunError(f"point {_describe(values)}: could not be run: {(r.error.splitlines() or ['?'])[-1]}")
    bad = failed(r.run_verdict)
    return Point(n, dict(values), name, FAIL if bad else PASS, str(path), r.run_dir, r.metrics,
                 _why(r.checks, r.problems) if bad else "", wall_s, run=n)


class _Slots:
    """Points run ``slots`` at a time on the suite's executors: a long-lived worker per slot here (its warm fork
    server included), or ``cluster``'s Dask workers. Each point is prepared here first, so that one that cannot
    be made is told from a run that could not (the worker says both with exit status 2)."""

    def __init__(self, slots: int, cluster: Engine | None, interrupt: threading.Event | None) -> None:
        self.slots, self.cluster, self.interrupt = slots, cluster, interrupt
        self.workers = Workers()
        self.serving: list[ServingWorker] = []
        self.local = threading.local()
        self.pool = ThreadPoolExecutor(max_workers=slots)
        self.futures: dict[Future, tuple] = {}
        self.stop = threading.Event()  # the user's signal, or the search done with runs still going
        threading.Thread(target=self._relay, daemon=True).start()

    def _relay(self) -> None:
        while not self.stop.wait(0.2):
            if self.interrupt is not None and self.interrupt.is_set():
                self.stop.set()
        self.workers.stop_all()  # each run stops in order: its log closed and sealed as interrupted

    def busy(self) -> int:
        return len(self.futures)

    def submit(self, key: tuple, n: int, values: dict[str, Any], name: str, path: Path) -> None:
        self.futures[self.pool.submit(self._one, n, values, name, path)] = key

    def next(self) -> tuple[tuple, Outcome]:
        done, _ = wait(list(self.futures), return_when=FIRST_COMPLETED)
        fut = min(done, key=lambda f: self.futures[f])  # several at once: in a fixed order
        return self.futures.pop(fut), fut.result()

    def _one(self, n: int, values: dict[str, Any], name: str, path: Path) -> Outcome:
        t0 = time.monotonic()
        try:  # an arm's address is the worker's: any address makes the plan
            plan = prepare(path, out=path.parent, robot_ip="127.0.0.1")
        except ScenarioError as exc:
            return Point(n, dict(values), name, ERROR, str(path), why=str(exc).splitlines()[-1].strip(),
                         wall_s=time.monotonic() - t0, run=n)
        except HilError as exc:
            return exc
        sc = plan.scenario
        job = Job(path.parent.name, path, duration_s=sc.duration_s, clock=sc.clock, plant=sc.plant)
        if self.cluster is not None:
            try:
                got = [r for _j, r in self.cluster.results([job], path.parent, self.stop)]
            except HilError as exc:  # the scheduler lost, or without workers: the search stops if it needs this point
                return exc
            if not got:  # cancelled before a worker took it
                return None
            r = got[0]
        else:
            if getattr(self.local, "worker", None) is None:
                self.local.worker = ServingWorker(self.workers)
                self.serving.append(self.local.worker)
            r = run_job(job, path.parent, self.workers, serving=self.local.worker)
        return _from_job(n, values, name, path, r, time.monotonic() - t0)

    def close(self) -> dict[tuple, Outcome]:
        """Stop what still runs (nobody asks for it) and end the workers; what those runs came to, by point."""
        self.stop.set()
        self.pool.shutdown(wait=True)
        for w in self.serving:
            w.close()
        if self.cluster is not None:
            self.cluster.close()
        left = {key: fut.result() for fut, key in self.futures.items() if fut.exception() is None}
        self.futures.clear()
        return left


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


def _drive(srch: _Search, points: _Points, slots: _Slots | None, interrupt: threading.Event | None,
           say: Callable[[str], None]) -> _Replay:
    """Run the points replays ask for (``slots`` at a time, or one by one here) until a replay needs no more."""
    lookahead = slots.slots if slots is not None else 1
    running: set[tuple] = set()
    halted = False  # a run came back interrupted: no more runs

    def record(key: tuple, got: Outcome) -> None:
        nonlocal halted
        running.discard(key)
        if got is None:
            halted = True
            return
        srch.results[key] = got
        if isinstance(got, Point):
            what = "ERROR" if got.verdict == ERROR else f"{got.verdict.upper():5} {_key_metric(got.metrics)}"
            count = f"[{got.run}/{srch.budget}]" if slots is None else f"[run {got.run}]"  # ahead: may pass the budget
            say(f"{count} {_describe(got.values)}: {what} ({got.wall_s:.1f} s)"
                + (f" - {got.why[:140]}" if got.why else ""))

    while True:
        if halted or (interrupt is not None and interrupt.is_set()):
            if slots is not None and slots.busy():
                record(*slots.next())
                continue
            return srch.replay(1, interrupted=True)
        rp = srch.replay(lookahead)
        if not rp.unknown:
            return rp
        for key, values in rp.unknown:
            if key in running:
                continue
            if slots is None:  # the first point without an answer, here and now
                n, name, path = points.make(values)
                record(key, _in_process(n, values, name, path, interrupt))
                break
            if slots.busy() >= slots.slots:
                break
            n, name, path = points.make(values)
            running.add(key)
            slots.submit(key, n, values, name, path)
        if slots is not None:
            record(*slots.next())


def search(scenario: str | Path, varies: list[str], *, budget: int = 20, out: str | Path | None = None, seed: int = 0,
           say: Callable[[str], None] = lambda s: None, interrupt: threading.Event | None = None,
           command: str = "", jobs: int | None = None, cluster: Engine | None = None) -> SearchResult:
    """Look for a failing run within ``varies`` (``FIELD=RANGE`` texts) in at most ``budget`` runs; write the
    smallest failing scenario to ``OUT/<name>-worst.yaml`` and every point to ``OUT/search.json``. Each point
    runs in this process (cold, as ``hil run``), or with ``jobs`` on that many worker slots of the suite's
    executor (warm), or on ``cluster``'s Dask workers (a ClusterRun): the same search either way (_Search)."""
    from hypothesis import HealthCheck, Phase, Verbosity, settings
    from hypothesis import strategies as st

    try:
        if budget < 1:
            raise SearchError(f"--budget {budget}: at least one run")
        if jobs is not None and jobs < 1:
            raise SearchError(f"--jobs {jobs}: at least one")
        parsed, base, labels = _request(Path(scenario), varies)
    except HilError:
        if cluster is not None:
            cluster.close()
        raise
    scenario = Path(scenario)
    base_name = str(base.get("name", scenario.stem))
    if out is None:
        out = Path("runs") / f"search-{base_name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n_slots = cluster.nthreads if cluster is not None else jobs or 1
    where = f" on {cluster.address} ({n_slots} worker thread(s))" if cluster is not None else (
        f", {jobs} at a time on worker slots" if jobs else "")
    say(f"search {base_name}: {'; '.join(v.text for v in parsed)}, budget {budget} run(s){where}, hypothesis seed "
        f"{seed}, output {out}")
    strategy = st.fixed_dictionaries({v.field: v.strategy() for v in parsed})
    conf = settings(max_examples=budget, database=None, deadline=None, phases=(Phase.generate, Phase.shrink),
                    suppress_health_check=list(HealthCheck), verbosity=Verbosity.quiet)
    srch = _Search(strategy, conf, seed, parsed, budget)
    slots = _Slots(n_slots, cluster, interrupt) if cluster is not None or jobs else None
    t0 = time.monotonic()
    made = _Points(base, base_name, parsed, labels, out)
    try:
        with _same_search():
            final = _drive(srch, made, slots, interrupt, say)
    finally:
        if slots is not None:  # a run ahead still going is stopped in order; one that finished is kept
            srch.results.update({k: got for k, got in slots.close().items() if isinstance(got, Point)})
    asked = set(final.asked)
    pts = [replace(srch.results[k], n=i) for i, k in enumerate(final.asked, 1)]
    spare = sorted((p for k, p in srch.results.items() if k not in asked and isinstance(p, Point)), key=lambda p: p.run)
    answered = {p.run for p in srch.results.values() if isinstance(p, Point)}
    cancelled = [str(f) for n, f in made.folders.items() if n not in answered]  # stopped (or failed) unasked for
    found = final.found if final.stopped is None else None  # no worst file of a search that could not be finished
    res = SearchResult(str(scenario), out, parsed, budget, seed, pts,
                       first_failure=next((p for p in pts if p.verdict == FAIL), None),
                       wall_s=time.monotonic() - t0, interrupted=final.interrupted, speculative=spare, jobs=n_slots,
                       cluster=cluster.address if cluster is not None else None)
    if found is not None:
        res.worst = pts[final.asked.index(srch.key(found))]
        data = yaml.safe_load(Path(res.worst.scenario_path).read_text())
        res.worst_path = out / f"{base_name}-worst.yaml"
        res.worst_path.write_text(_header(res, res.worst, command) + yaml.safe_dump(data, sort_keys=False))
    (out / "search.json").write_text(json.dumps({
        "scenario": res.scenario, "vary": [v.text for v in parsed], "budget": budget, "seed": seed,
        "jobs": res.jobs, "cluster": res.cluster,
        "runs": len(res.points), "wall_s": res.wall_s, "interrupted": res.interrupted,
        "worst": asdict(res.worst) if res.worst else None, "worst_path": str(res.worst_path) if res.worst_path else None,
        "first_failure": asdict(res.first_failure) if res.first_failure else None,
        "points": [asdict(p) for p in res.points],
        "speculative": [asdict(p) for p in res.speculative], "not_finished": cancelled,
        "stopped": str(final.stopped) if final.stopped is not None else None}, indent=2, default=str))
    if final.stopped is not None:
        raise final.stopped
    return res


def _request(scenario: Path, varies: list[str]) -> tuple[list[Vary], dict, list[str]]:
    """The --vary ranges, the base scenario's data and each field's label; a SearchError for what cannot be searched."""
    if not varies:
        raise SearchError("--vary: give at least one FIELD=RANGE to search over")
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
    return parsed, base, [lab if labels.count(lab) == 1 else v.field for v, lab in zip(parsed, labels)]
