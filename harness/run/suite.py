"""Suite files: which scenarios a suite runs, expanded into one ``Job`` per run.

A suite is YAML::

    name: nightly
    scenarios:
      - default.yaml                      # a file or a glob, relative to the suite file
      - file: default_d*.yaml             # the same, with overrides
        seed: 3                           # seed / clock / plant: run_scenario's overrides
        repeat: 5                         # runs of each, judged together (harness.run.repeat; id unchanged)
        set: {duration_s: 4}              # any scenario fields (mappings merge), written as a new file
        id: d-short                       # the job's name (default: the scenario's name)
      - matrix:                           # base x paths x disturbances x controllers
          base: default.yaml
          paths: {hypo: {kind: hypotrochoid, c: 0.05, centre: [0.55, 0, 0.25]}, petal: {...}}
          disturbances: {d0: [], d1: [{kind: actuator_fault, gain: -0.6, onset_s: 2}]}
          controllers: {ct: {kind: computed_torque}}
          set: {duration_s: 5}
      - sweep:                            # base x every value of every field (a cartesian product)
          base: computed_torque.yaml
          set: {duration_s: 2, disturbances: [{kind: payload, mass: 0.5, onset_s: 1}]}  # applied before vary
          vary:                           # a dotted path into the scenario: a key, or a list's index
            jitter.command_latency.constant_ms: {start: 0, stop: 5, step: 2.5, as: lat}   # 0, 2.5, 5
            disturbances.0.mass: [0.5, 1, 2]                        # a list of values
            controller.kp: {values: [200, 400], as: kp}
            seed: {random: {low: 0, high: 99}, samples: 3, seed: 7} # 3 draws, the same every time
            jitter.state_latency.constant_ms: {random: {choices: [1, 4]}, samples: 2, as: slat}
          # and seed / clock / plant overrides for run_scenario, as for a matrix
    tolerances: {ee_rmse_m: {rel: 0.05}}  # regression tolerances over the defaults (harness.evaluate.baseline)

A matrix variant is named ``<base name>-<path>-<disturbance>-<controller>``
(axes left out keep the base's value and add nothing to the name); its ``Job.axes`` records the base
name and each label, so the report's matrix view never parses names. A sweep point
is named ``<base name>-<label>_<value>-...`` in the order of ``vary``, e.g.
``computed_torque-lat_2.5-mass_1-kp_400-seed_94-slat_4``: the label is ``as:`` or the path's last key,
the value is written with 6 significant digits (``e+`` as ``e``) and any
character outside ``[A-Za-z0-9_.-]`` as ``_``; a value that is a mapping or a
list is named by its index in the field's values.

A sweep field takes a list, ``{values: [...]}``, a range ``{start, stop, step}``
(stop included when it is a whole number of steps from start, within 1e-9 of a
step; all three ints give ints) or seeded random samples ``{random: {low, high}
| {choices: [...]}, samples: N, seed: S}`` (uniform in [low, high), or integers
in [low, high] when both are ints; ``seed`` defaults to 0, so a suite draws the
same points on every run). A value drawn twice runs once. The path must exist in
the validated base scenario (defaults count: ``jitter.command_latency`` can be
swept in a scenario that never mentions jitter); a missing one is a SuiteError
naming the suite, the entry and the field. At most ``MAX_POINTS`` per sweep and
``MAX_JOBS`` per suite, counted before anything is drawn or written (a random
field counts its ``samples``, at most ``MAX_POINTS``); SIGINT/SIGTERM during the
expansion stop it (``load_suite``'s ``interrupt``).

Variants, sweep points and ``set`` entries become scenario files under
``OUT/scenarios/``; every job's scenario is validated here, and one that does
not validate becomes a job that fails with the reason, so one bad entry (or
point) does not stop the suite.
"""

from __future__ import annotations

import copy
import glob
import threading
import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml
from pydantic import Field, ValidationError

from harness.contract.errors import Interrupted, ScenarioError, SuiteError
from harness.contract.files import load_yaml
from harness.contract.scenario import MAX_REPEAT, anchor_files, load_scenario, parse_scenario
from harness.contract.strict import Strict
from harness.contract.vocabulary import Clock
from harness.model.robots import load_robot


class _Overrides(Strict):
    seed: int | None = Field(None, ge=0)
    clock: str | None = None
    plant: str | None = None
    repeat: int | None = Field(None, ge=1, le=MAX_REPEAT, description="runs of each of the entry's scenarios "
                               "(harness.run.repeat); default: the scenario's repeat")
    set: dict[str, Any] = {}


class FileEntry(_Overrides):
    file: str
    id: str | None = Field(None, pattern=r"^[A-Za-z0-9_.-]+$")


class Matrix(_Overrides):
    base: str
    paths: dict[str, dict] | None = None
    disturbances: dict[str, list[dict]] | None = None
    controllers: dict[str, dict] | None = None


AXIS_NAMES = {"path": "path", "disturbances": "disturbance", "controller": "controller"}  # scenario field -> axis


class MatrixEntry(Strict):
    matrix: Matrix


NAME = r"^[A-Za-z0-9_.-]+$"
MAX_POINTS = 1000  # a sweep bigger than this is a typo in a step, not a night's work
MAX_JOBS = 2000  # and a suite: the nightly is a few dozen; two thousand runs are a day on two cores
RANGE_TOL = 1e-9  # of a step: stop is included when it is a whole number of steps from start within this


class _Axis(Strict):
    label: str | None = Field(None, alias="as", pattern=NAME)


class Values(_Axis):
    values: list[Any] = Field(..., min_length=1)


class Range(_Axis):
    start: int | float
    stop: int | float
    step: int | float


class Uniform(Strict):
    low: int | float
    high: int | float


class Choices(Strict):
    choices: list[Any] = Field(..., min_length=1)


class RandomSamples(_Axis):
    random: Uniform | Choices
    samples: int = Field(..., ge=1, le=MAX_POINTS, description="draws; checked before any is drawn")
    seed: int = Field(0, ge=0)


class Sweep(_Overrides):
    base: str
    vary: dict[str, Any] = Field(..., min_length=1)


class SweepEntry(Strict):
    sweep: Sweep


class SuiteSpec(Strict):
    name: str = Field(..., pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    scenarios: list[str | FileEntry | MatrixEntry | SweepEntry] = Field(..., min_length=1)
    tolerances: dict[str, dict[str, float]] = {}


@dataclass
class Job:
    id: str
    scenario_path: Path
    overrides: dict[str, Any] = field(default_factory=dict)  # seed/clock/plant for run_scenario
    duration_s: float = 10.0
    clock: str = Clock.LOCKSTEP.value
    error: str | None = None  # the scenario does not validate: the job fails without running
    source: str = ""  # which suite entry made it
    plant: str = "sim"  # the validated scenario's plant: an arm plant (fr3) needs a worker that owns such an arm
    repeat: int = 1  # the validated scenario's runs (the entry's repeat, else its own): the job's time budget
    # a matrix variant's base name and labels by axis (path, disturbance, controller): the report's matrix view reads these,
    # not the name, which a label with a dash would make ambiguous
    axes: dict[str, str] = field(default_factory=dict)


@dataclass
class Suite:
    spec: SuiteSpec
    path: Path
    jobs: list[Job]


def _merge(base: dict, extra: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _files(pattern: str, root: Path, where: str) -> list[Path]:
    p = Path(pattern)
    full = str(p if p.is_absolute() else root / p)
    hits = sorted(Path(h) for h in glob.glob(full))
    if not hits:
        raise SuiteError(f"{where}: {pattern!r} matches no file (relative to {root})")
    return hits


def _overrides(e: _Overrides) -> dict[str, Any]:
    return {k: v for k, v in (("seed", e.seed), ("clock", e.clock), ("plant", e.plant), ("repeat", e.repeat))
            if v is not None}


def _suffix(ov: dict[str, Any]) -> str:
    # repeats of a scenario are that scenario: its history goes on under the same id
    return "".join(f"@{k}={v}" for k, v in sorted(ov.items()) if k != "repeat")


def _validated(job: Job, data: dict | None) -> Job:
    """Fill duration/clock from the scenario (file, or ``data`` about to be written); record why it fails."""
    try:
        if data is None:
            sc = load_scenario(job.scenario_path, job.overrides, robots=load_robot)
        else:
            sc = parse_scenario(yaml.safe_dump(data, sort_keys=False), str(job.scenario_path), job.overrides,
                                robots=load_robot, folder=job.scenario_path.parent)
        job.duration_s, job.clock, job.plant, job.repeat = sc.duration_s, sc.clock, sc.plant, sc.repeat
    except ScenarioError as exc:
        job.error = str(exc)
    return job


def _write_variant(out: Path, name: str, data: dict) -> Path:
    d = out / "scenarios"
    d.mkdir(parents=True, exist_ok=True)
    p = d / f"{name}.yaml"
    p.write_text(yaml.safe_dump({**data, "name": name}, sort_keys=False))
    return p


def _read(path: Path, where: str) -> dict:
    try:
        data = load_yaml(path, SuiteError, what="scenario")
    except SuiteError as exc:
        raise SuiteError(f"{where}: {exc}") from None
    if not isinstance(data, dict):
        raise SuiteError(f"{where}: {path} is not a mapping of scenario fields")
    return anchor_files(data, path.parent)


# ---------------------------------------------------------------- fields by dotted path (sweeps, hil search)


def _keys(path: str) -> list[str | int]:
    return [int(k) if k.isdigit() else k for k in path.split(".")]


def missing_field(fields: Any, path: str) -> str | None:
    """Why ``path`` (``jitter.command_latency.constant_ms``, ``disturbances.0.mass``) names nothing in ``fields``
    (a scenario's fields, defaults included: see ``scenario_fields``); None when it names a field."""
    here = fields
    keys = _keys(path)
    for n, k in enumerate(keys):
        at = ".".join(str(x) for x in keys[:n]) or "the scenario"
        if isinstance(here, dict):
            if str(k) not in here:
                return f"{at} has no field {str(k)!r} (it has {', '.join(sorted(map(str, here)))})"
            here = here[str(k)]
        elif isinstance(here, list):
            if not isinstance(k, int) or k >= len(here):
                return f"{at} is a list of {len(here)}, and {k!r} is not an index in it"
            here = here[k]
        else:
            return f"{at} is {here!r}, which has no fields (set it to a mapping first, with set:)"
    return None


def set_field(data: dict, path: str, value: Any) -> dict:
    """A copy of scenario ``data`` with ``path`` set to ``value``; a mapping missing on the way is made empty (the
    schema's defaults fill it), so check the path with ``missing_field`` first."""
    out = copy.deepcopy(data)
    here: Any = out
    keys = _keys(path)
    for k in keys[:-1]:
        if isinstance(here, list):
            here = here[int(k)]
        else:
            if not isinstance(here.get(str(k)), (dict, list)):
                here[str(k)] = {}
            here = here[str(k)]
    last = keys[-1]
    if isinstance(here, list):
        here[int(last)] = copy.deepcopy(value)
    else:
        here[str(last)] = copy.deepcopy(value)
    return out


def scenario_fields(data: dict, source: Path) -> dict:
    """Every field of scenario ``data`` once validated, defaults included; ``data`` itself if it does not validate
    (its points will then say why, as error jobs)."""
    try:
        sc = parse_scenario(yaml.safe_dump(data, sort_keys=False), str(source), robots=load_robot, folder=source.parent)
    except ScenarioError:
        return data
    return sc.model_dump(mode="python")


def label_of(path: str) -> str:
    """The name part of a swept field: its last key (``constant_ms``, ``mass``), not a list index."""
    return next((k for k in reversed(_keys(path)) if isinstance(k, str)), path)


def value_text(value: Any, index: int) -> str:
    """A value as it appears in a scenario name: numbers with 6 significant digits, anything else that is not a
    scalar by its ``index`` among the field's values; only characters of the name pattern."""
    if isinstance(value, bool):
        text = str(value).lower()
    elif isinstance(value, (int, float)):
        text = f"{value:.6g}".replace("e+", "e")
    elif isinstance(value, str):
        text = value
    else:
        text = str(index)
    return re.sub(r"[^A-Za-z0-9_.-]", "_", text) or "_"


def point_name(base: str, parts: list[tuple[str, str]]) -> str:
    return "-".join([base, *(f"{label}_{text}" for label, text in parts)])


def read_scenario_data(path: Path, where: str) -> dict:
    """A scenario file's fields, its relative files made absolute (so a copy written elsewhere still finds them)."""
    return _read(path, where)


def _file_jobs(e: FileEntry, root: Path, out: Path, where: str, stop: Callable[[], None]) -> list[Job]:
    files = _files(e.file, root, where)
    if e.id and len(files) > 1:
        raise SuiteError(f"{where}: id {e.id!r} given for a glob matching {len(files)} files")
    ov = _overrides(e)
    jobs = []
    for f in files:
        stop()
        data = _read(f, where)
        name = e.id or str(data.get("name", f.stem))
        if e.set or e.id:
            merged = _merge(data, e.set)
            p = _write_variant(out, name, merged)
            jobs.append(_validated(Job(name + _suffix(ov), p, ov, source=where), {**merged, "name": name}))
        else:
            jobs.append(_validated(Job(name + _suffix(ov), f, ov, source=where), None))
    return jobs


def _matrix_jobs(m: Matrix, root: Path, out: Path, where: str, stop: Callable[[], None]) -> list[Job]:
    base_files = _files(m.base, root, where)
    if len(base_files) != 1:
        raise SuiteError(f"{where}: matrix base must be one file, {m.base!r} matches {len(base_files)}")
    base = _merge(_read(base_files[0], where), m.set)
    axes = [(field_, ax) for field_, ax in (("path", m.paths), ("disturbances", m.disturbances), ("controller", m.controllers))
            if ax]
    for field_, ax in axes:
        if not ax:
            raise SuiteError(f"{where}: matrix axis {field_} is empty")
    ov = _overrides(m)
    jobs = []
    for combo in itertools.product(*[list(ax.items()) for _f, ax in axes]):
        stop()
        data = copy.deepcopy(base)
        for (field_, _ax), (_label, value) in zip(axes, combo):
            data[field_] = copy.deepcopy(value)
        data = anchor_files(data, root)  # a matrix controller's files are relative to the suite file
        name = "-".join([str(base.get("name", base_files[0].stem)), *(label for label, _v in combo)])
        p = _write_variant(out, name, data)
        axes_of = {"base": str(base.get("name", base_files[0].stem)),
                   **{AXIS_NAMES[f]: label for (f, _ax), (label, _v) in zip(axes, combo)}}
        jobs.append(_validated(Job(name + _suffix(ov), p, ov, source=where, axes=axes_of), {**data, "name": name}))
    return jobs


def _distinct(values: list[Any]) -> list[Any]:
    out, seen = [], set()
    for v in values:
        key = yaml.safe_dump(v)
        if key not in seen:
            seen.add(key)
            out.append(v)
    return out


def _axis(spec: Any, where: str) -> Values | Range | RandomSamples:
    if isinstance(spec, list):
        spec = {"values": spec}
    if not isinstance(spec, dict):
        raise SuiteError(f"{where}: a list, {{values: [...]}}, {{start, stop, step}} or {{random: ..., samples: N}}, "
                         f"not {spec!r}")
    kind = Values if "values" in spec else RandomSamples if "random" in spec else Range
    try:
        ax = kind.model_validate(spec)
    except ValidationError as exc:
        raise SuiteError(f"{where}: " + "; ".join(
            f"{'.'.join(str(x) for x in e['loc']) or kind.__name__.lower()}: {e['msg']}" for e in exc.errors())) from None
    return ax


def _range_size(ax: Range, where: str) -> int:
    if ax.step == 0:
        raise SuiteError(f"{where}: step is 0")
    span = (ax.stop - ax.start) / ax.step
    if not math.isfinite(span):
        raise SuiteError(f"{where}: a range from {ax.start} to {ax.stop} by {ax.step} is not countable")
    if span < -RANGE_TOL:
        raise SuiteError(f"{where}: a step of {ax.step} never goes from {ax.start} to {ax.stop}")
    n = math.floor(span + RANGE_TOL) + 1
    if n > MAX_POINTS:
        raise SuiteError(f"{where}: {n} values, more than {MAX_POINTS}")
    return n


def axis_size(spec: Any, where: str) -> int:
    """How many values a sweep field gives at most, without making them (a random field: its draws, or
    fewer when it has fewer distinct values)."""
    ax = _axis(spec, where)
    if isinstance(ax, Values):
        return len(ax.values)
    if isinstance(ax, Range):
        return _range_size(ax, where)
    r = ax.random
    if isinstance(r, Choices):
        return min(ax.samples, len(r.choices))
    if isinstance(r.low, int) and isinstance(r.high, int):
        return min(ax.samples, max(r.high - r.low + 1, 0))
    return ax.samples


def axis_values(spec: Any, where: str) -> tuple[str | None, list[Any]]:
    """A sweep field's label (``as:``) and values, from a list, ``{values}``, ``{start, stop, step}`` or
    ``{random, samples, seed}``."""
    ax = _axis(spec, where)
    if isinstance(ax, Values):
        values = list(ax.values)
    elif isinstance(ax, Range):
        n = _range_size(ax, where)
        ints = all(isinstance(x, int) for x in (ax.start, ax.stop, ax.step))
        # start + i*step, not a running sum: no drift; 12 digits drop the float noise (0.30000000000000004)
        values = [ax.start + i * ax.step if ints else float(f"{ax.start + i * ax.step:.12g}") for i in range(n)]
    else:
        rng = np.random.default_rng(ax.seed)
        r = ax.random
        if isinstance(r, Choices):
            values = [r.choices[int(i)] for i in rng.integers(0, len(r.choices), size=ax.samples)]
        elif isinstance(r.low, int) and isinstance(r.high, int):
            if r.high < r.low:
                raise SuiteError(f"{where}: random high {r.high} is below low {r.low}")
            values = [int(v) for v in rng.integers(r.low, r.high, size=ax.samples, endpoint=True)]
        else:
            if r.high < r.low:
                raise SuiteError(f"{where}: random high {r.high} is below low {r.low}")
            values = [float(v) for v in rng.uniform(r.low, r.high, size=ax.samples)]
    return ax.label, _distinct(values)


def _sweep_size(sw: Sweep, where: str) -> int:
    size = 1
    for path_, spec in sw.vary.items():
        size *= axis_size(spec, f"{where}: sweep field {path_!r}")
    if size > MAX_POINTS:
        raise SuiteError(f"{where}: the sweep has {size} points, more than {MAX_POINTS}")
    return size


def _sweep_jobs(sw: Sweep, root: Path, out: Path, where: str, stop: Callable[[], None]) -> list[Job]:
    _sweep_size(sw, where)  # before the base is read or a value drawn
    base_files = _files(sw.base, root, where)
    if len(base_files) != 1:
        raise SuiteError(f"{where}: sweep base must be one file, {sw.base!r} matches {len(base_files)}")
    base_file = base_files[0]
    base = _merge(_read(base_file, where), sw.set)
    fields = scenario_fields(base, base_file)
    axes: list[tuple[str, str, list[Any]]] = []
    for path_, spec in sw.vary.items():
        why = missing_field(fields, path_)
        if why:
            raise SuiteError(f"{where}: sweep field {path_!r} is not a field of {base_file.name}: {why}")
        label, values = axis_values(spec, f"{where}: sweep field {path_!r}")
        axes.append((path_, label or label_of(path_), values))
    labels = [label for _p, label, _v in axes]
    for label in labels:
        if labels.count(label) > 1:
            raise SuiteError(f"{where}: two sweep fields are both labelled {label!r} in the names; give one an as: label")
    base_name = str(base.get("name", base_file.stem))
    ov = _overrides(sw)
    jobs = []
    for combo in itertools.product(*[list(enumerate(v)) for _p, _l, v in axes]):
        stop()
        data = base
        for (path_, _l, _v), (_i, value) in zip(axes, combo):
            data = set_field(data, path_, value)
        data = anchor_files(data, root)  # a swept or set controller's files are relative to the suite file
        name = point_name(base_name, [(label, value_text(value, i)) for (_p, label, _v), (i, value) in zip(axes, combo)])
        p = _write_variant(out, name, data)
        jobs.append(_validated(Job(name + _suffix(ov), p, ov, source=where), {**data, "name": name}))
    return jobs


def _entry_size(e: str | FileEntry | MatrixEntry | SweepEntry, root: Path, where: str) -> int:
    """The jobs an entry makes, counted without reading a scenario or drawing a value."""
    if isinstance(e, SweepEntry):
        return _sweep_size(e.sweep, where)
    if isinstance(e, MatrixEntry):
        m = e.matrix
        return math.prod(len(ax) for ax in (m.paths, m.disturbances, m.controllers) if ax)
    return len(_files(e if isinstance(e, str) else e.file, root, where))


def read_suite_spec(path: str | Path) -> SuiteSpec:
    """A suite file's entries, validated and counted (at most ``MAX_JOBS``) without reading a scenario,
    drawing a value or writing anything."""
    path = Path(path)
    raw = load_yaml(path, SuiteError, what="suite")
    try:
        spec = SuiteSpec.model_validate(raw)
    except ValidationError as exc:
        lines = [f"{path}: {len(exc.errors())} problem(s):"]
        lines += [f"  field {'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise SuiteError("\n".join(lines)) from None
    sizes = [_entry_size(e, path.parent, f"{path}: scenarios.{i}") for i, e in enumerate(spec.scenarios)]
    if sum(sizes) > MAX_JOBS:
        big = sorted(range(len(sizes)), key=lambda i: -sizes[i])[:3]
        raise SuiteError(f"{path}: {sum(sizes)} scenarios, more than the {MAX_JOBS} a suite may have (the largest "
                         f"entries: {', '.join(f'scenarios.{i} with {sizes[i]}' for i in big)}); split it into suites")
    return spec


def load_suite(path: str | Path, out: str | Path, interrupt: threading.Event | None = None) -> Suite:
    """Read and expand a suite (``read_suite_spec`` first); variant scenario files are written under ``out``;
    ``interrupt`` (set by SIGINT/SIGTERM) stops the expansion with ``Interrupted``."""
    path, out = Path(path), Path(out)

    def stop() -> None:
        if interrupt is not None and interrupt.is_set():
            raise Interrupted(f"{path}: stopped by a signal while its scenarios were being expanded; nothing ran")

    spec = read_suite_spec(path)
    root = path.parent
    jobs: list[Job] = []
    for i, e in enumerate(spec.scenarios):
        where = f"{path}: scenarios.{i}"
        if isinstance(e, str):
            e = FileEntry(file=e)
        if isinstance(e, MatrixEntry):
            jobs += _matrix_jobs(e.matrix, root, out, where, stop)
        elif isinstance(e, SweepEntry):
            jobs += _sweep_jobs(e.sweep, root, out, where, stop)
        else:
            jobs += _file_jobs(e, root, out, where, stop)
    seen: dict[str, str] = {}
    for j in jobs:
        if j.id in seen:
            raise SuiteError(f"{j.source}: job {j.id!r} also comes from {seen[j.id]}; give one an id or different overrides")
        seen[j.id] = j.source
    return Suite(spec, path, jobs)
