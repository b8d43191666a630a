"""Suite files: which scenarios a suite runs, expanded into one ``Job`` per run.

A suite is YAML::

    name: nightly
    scenarios:
      - default.yaml                      # a file or a glob, relative to the suite file
      - file: default_d*.yaml             # the same, with overrides
        seed: 3                           # seed / clock / plant: run_scenario's overrides
        set: {duration_s: 4}              # any scenario fields (mappings merge), written as a new file
        id: d-short                       # the job's name (default: the scenario's name)
      - matrix:                           # base x paths x disturbances x controllers
          base: default.yaml
          paths: {hypo: {kind: hypotrochoid, c: 0.05, centre: [0.55, 0, 0.25]}, petal: {...}}
          disturbances: {d0: [], d1: [{kind: actuator_fault, gain: -0.6, onset_s: 2}]}
          controllers: {ct: {kind: computed_torque}}
          set: {duration_s: 5}
    tolerances: {ee_rmse_m: {rel: 0.05}}  # regression tolerances over the defaults (harness.evaluate.baseline)

A matrix variant is named ``<base name>-<path>-<disturbance>-<controller>``
(axes left out keep the base's value and add nothing to the name). Variants and
``set`` entries become scenario files under ``OUT/scenarios/``; every job's
scenario is validated here, and one that does not validate becomes a job that
fails with the reason, so one bad entry does not stop the suite.
"""

from __future__ import annotations

import copy
import glob
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, ValidationError

from harness.contract.errors import ScenarioError, SuiteError
from harness.contract.scenario import anchor_files, load_scenario, parse_scenario
from harness.contract.strict import Strict
from harness.model.robots import load_robot


class _Overrides(Strict):
    seed: int | None = Field(None, ge=0)
    clock: str | None = None
    plant: str | None = None
    set: dict[str, Any] = {}


class FileEntry(_Overrides):
    file: str
    id: str | None = Field(None, pattern=r"^[A-Za-z0-9_.-]+$")


class Matrix(_Overrides):
    base: str
    paths: dict[str, dict] | None = None
    disturbances: dict[str, list[dict]] | None = None
    controllers: dict[str, dict] | None = None


class MatrixEntry(Strict):
    matrix: Matrix


class SuiteSpec(Strict):
    name: str = Field(..., pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    scenarios: list[str | FileEntry | MatrixEntry] = Field(..., min_length=1)
    tolerances: dict[str, dict[str, float]] = {}


@dataclass
class Job:
    id: str
    scenario_path: Path
    overrides: dict[str, Any] = field(default_factory=dict)  # seed/clock/plant for run_scenario
    duration_s: float = 10.0
    clock: str = "lockstep"
    error: str | None = None  # the scenario does not validate: the job fails without running
    source: str = ""  # which suite entry made it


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
    return {k: v for k, v in (("seed", e.seed), ("clock", e.clock), ("plant", e.plant)) if v is not None}


def _suffix(ov: dict[str, Any]) -> str:
    return "".join(f"@{k}={v}" for k, v in sorted(ov.items()))


def _validated(job: Job, data: dict | None) -> Job:
    """Fill duration/clock from the scenario (file, or ``data`` about to be written); record why it fails."""
    try:
        if data is None:
            sc = load_scenario(job.scenario_path, job.overrides, robots=load_robot)
        else:
            sc = parse_scenario(yaml.safe_dump(data, sort_keys=False), str(job.scenario_path), job.overrides,
                                robots=load_robot, folder=job.scenario_path.parent)
        job.duration_s, job.clock = sc.duration_s, sc.clock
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
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SuiteError(f"{where}: cannot read {path}: {exc}") from None
    if not isinstance(data, dict):
        raise SuiteError(f"{where}: {path} is not a mapping of scenario fields")
    return anchor_files(data, path.parent)


def _file_jobs(e: FileEntry, root: Path, out: Path, where: str) -> list[Job]:
    files = _files(e.file, root, where)
    if e.id and len(files) > 1:
        raise SuiteError(f"{where}: id {e.id!r} given for a glob matching {len(files)} files")
    ov = _overrides(e)
    jobs = []
    for f in files:
        data = _read(f, where)
        name = e.id or str(data.get("name", f.stem))
        if e.set or e.id:
            merged = _merge(data, e.set)
            p = _write_variant(out, name, merged)
            jobs.append(_validated(Job(name + _suffix(ov), p, ov, source=where), {**merged, "name": name}))
        else:
            jobs.append(_validated(Job(name + _suffix(ov), f, ov, source=where), None))
    return jobs


def _matrix_jobs(m: Matrix, root: Path, out: Path, where: str) -> list[Job]:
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
        data = copy.deepcopy(base)
        for (field_, _ax), (_label, value) in zip(axes, combo):
            data[field_] = copy.deepcopy(value)
        data = anchor_files(data, root)  # a matrix controller's files are relative to the suite file
        name = "-".join([str(base.get("name", base_files[0].stem)), *(label for label, _v in combo)])
        p = _write_variant(out, name, data)
        jobs.append(_validated(Job(name + _suffix(ov), p, ov, source=where), {**data, "name": name}))
    return jobs


def load_suite(path: str | Path, out: str | Path) -> Suite:
    """Read and expand a suite; variant scenario files are written under ``out``."""
    path, out = Path(path), Path(out)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise SuiteError(f"{path}: cannot read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise SuiteError(f"{path}: not valid YAML: {exc}") from None
    try:
        spec = SuiteSpec.model_validate(raw)
    except ValidationError as exc:
        lines = [f"{path}: {len(exc.errors())} problem(s):"]
        lines += [f"  field {'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise SuiteError("\n".join(lines)) from None
    root = path.parent
    jobs: list[Job] = []
    for i, e in enumerate(spec.scenarios):
        where = f"{path}: scenarios.{i}"
        if isinstance(e, str):
            e = FileEntry(file=e)
        jobs += _matrix_jobs(e.matrix, root, out, where) if isinstance(e, MatrixEntry) else _file_jobs(e, root, out, where)
    seen: dict[str, str] = {}
    for j in jobs:
        if j.id in seen:
            raise SuiteError(f"{j.source}: job {j.id!r} also comes from {seen[j.id]}; give one an id or different overrides")
        seen[j.id] = j.source
    return Suite(spec, path, jobs)
