"""Training data from real runs: excitation (or passive) scenarios through the whole loop.

``collect`` writes one scenario file per trajectory and runs it with
``run_scenario`` (plant and controller processes over Zenoh, MCAP recorder),
so what a model learns from is exactly what a log holds; pointing the
scenarios at ``plant: fr3`` later needs no change here. A folder is a data
set: ``DIR/scenarios/traj_NNNN.yaml``, ``DIR/runs/traj_NNNN-*/run.mcap`` and
``DIR/collect.json`` (the manifest the loader reads). Trajectory i depends only
on (seed, i), so asking for more trajectories in the same folder keeps the
ones already there and runs only the new ones. ``indices`` runs chosen trajectories
instead of 0..K-1 (active learning picks them, ``hil active``); the folder keeps
every trajectory it already holds either way.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable, Literal, Sequence

import numpy as np
import yaml

from harness.contract import vocabulary as vocab
from harness.contract.errors import CollectError
from harness.contract.robot_file import anchor_robot
from harness.contract.vocabulary import Clock, Outcome
from harness.log.manifest import MANIFEST, Manifest, TrajectoryRecord
from harness.model.robots import load_robot

Kind = Literal["actuated", "passive"]
START_MARGIN = 0.15  # fraction of each joint range kept free at both ends for start poses
PASSIVE_DQ_FRAC = 0.1  # passive start velocities: uniform within this fraction of the velocity limits



def trajectory_scenario(robot: str, kind: Kind, index: int, seed: int, steps: int, rate_hz: float,
                        excitation: str = "computed_torque") -> dict:
    """The scenario of trajectory ``index``: a function of its arguments only."""
    r = load_robot(robot)
    rng = np.random.default_rng([seed, index])
    lo, hi = np.asarray(r.q_min, float), np.asarray(r.q_max, float)
    span = hi - lo
    q0 = rng.uniform(lo + START_MARGIN * span, hi - START_MARGIN * span)
    if kind == "passive":
        dq0 = rng.uniform(-1.0, 1.0, r.nq) * PASSIVE_DQ_FRAC * np.asarray(r.dq_max, float)
        controller = {"kind": "zero_torque"}
    else:
        dq0 = np.zeros(r.nq)
        # the default mode is left out, so scenario files (and the manifest's hashes of them) stay as they were
        controller = {"kind": "excitation"} if excitation == "computed_torque" else {"kind": "excitation", "mode": excitation}
    return {
        "name": f"traj_{index:04d}",
        "description": f"{kind} excitation data for {robot}, trajectory {index} of data seed {seed}",
        "robot": robot,
        "plant": "sim",
        "clock": Clock.LOCKSTEP.value,  # plant time: the data do not depend on how busy the machine is
        "duration_s": steps / rate_hz,
        "control_rate_hz": rate_hz,
        "seed": int(seed * 100_003 + index),
        "controller": controller,
        "path": {"kind": "hold"},
        "initial": {"q": [round(float(v), 6) for v in q0], "dq": [round(float(v), 6) for v in dq0]},
        # torque clamps are expected (excitation works near the limits); only errors fail a run
        "checks": {"allow_error_events": False},
    }


ATTEMPTS = 3  # a run that did not finish is tried again: the data are deterministic, the start-up is not


def _run_one(scenario_path: str, runs_dir: str) -> tuple[str | None, str, list[str]]:
    # a worker process: one run_scenario each, ports and namespaces are fresh per run
    from harness.contract.errors import RunError
    from harness.run.runner import run_scenario

    notes: list[str] = []
    for attempt in range(1, ATTEMPTS + 1):
        try:
            res = run_scenario(scenario_path, out=runs_dir)
        except RunError as exc:
            notes.append(f"attempt {attempt}: {exc}")
            continue
        if res.outcome == vocab.FINISHED and not res.problems:
            return str(res.log_path), res.outcome, notes  # earlier failed attempts stay on record
        why = "; ".join([*res.problems, *(e.detail for e in res.events if e.severity == vocab.ERROR)])
        notes.append(f"attempt {attempt}: {res.outcome}: {why}")
    return None, Outcome.FAILED, notes


def _manifest(out: Path, fresh: "Manifest") -> "Manifest":
    """The folder's manifest, which must be for the same collection as ``fresh`` (else ``fresh``)."""
    if not (out / MANIFEST).exists():
        return fresh
    man = Manifest.load(out)
    want = (fresh.robot, fresh.kind, float(fresh.control_rate_hz), fresh.steps, fresh.seed, fresh.excitation)
    have = (man.robot, man.kind, float(man.control_rate_hz), man.steps, man.seed, man.excitation)
    if want != have:
        raise CollectError(f"{out} holds data for (robot, kind, rate, steps, seed, excitation) = {have}, "
                           f"not {want}; use another --out folder")
    return man


def _scenarios_to_run(out: Path, scenario_of: Callable[[int], dict], wanted: list[int],
                      done: dict) -> list[tuple[int, Path, str]]:
    """(index, scenario file, its digest) of each wanted trajectory the folder does not hold as it would be
    made now; their scenario files written."""
    todo: list[tuple[int, Path, str]] = []
    for i in wanted:
        text = yaml.safe_dump(scenario_of(i), sort_keys=False)
        digest = hashlib.sha256(text.encode()).hexdigest()
        path = out / "scenarios" / f"traj_{i:04d}.yaml"
        if i in done and done[i].scenario_sha256 == digest:
            continue
        path.write_text(text)
        todo.append((i, path, digest))
    return todo


def _run_all(todo: list[tuple[int, Path, str]], runs: Path, jobs: int, finish: Callable) -> None:
    """Each scenario run (``jobs`` at a time), ``finish(i, path, digest, result)`` called as each ends."""
    if jobs == 1:
        for i, path, digest in todo:
            finish(i, path, digest, _run_one(str(path), str(runs)))
        return
    if not todo:
        return
    # spawn, not fork: each worker opens its own Zenoh sessions, which must not inherit ours
    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(_run_one, str(p), str(runs)): (i, p, d) for i, p, d in todo}
        for fut in as_completed(futs):
            i, p, d = futs[fut]
            try:
                res = fut.result()
            except Exception as exc:  # a crashed worker is one failed trajectory, not a lost collection
                res = (None, Outcome.FAILED, [f"{type(exc).__name__}: {exc}"])
            finish(i, p, d, res)


def collect(
    robot: str,
    trajectories: int,
    kind: Kind,
    out: str | Path,
    *,
    jobs: int = 1,
    seed: int = 0,
    steps: int = 1000,
    rate_hz: float = 100.0,
    excitation: str = "computed_torque",
    say: Callable[[str], None] = print,
    indices: Sequence[int] | None = None,
) -> Manifest:
    """Trajectories 0..trajectories-1 into ``out`` or, with ``indices``, exactly those (``trajectories`` is then
    ignored); either way the trajectories the folder already holds stay in its manifest."""
    robot = str(anchor_robot(robot, Path.cwd()))  # the trajectory scenarios live elsewhere: a file by its full path
    load_robot(robot)  # an unknown robot fails before any folder is made
    if indices is not None:
        indices = sorted(set(int(i) for i in indices))
        if not indices or indices[0] < 0:
            raise CollectError(f"indices {indices}: need at least one, none negative")
        trajectories = len(indices)
    if trajectories < 1 or steps < 2 or jobs < 1:
        raise CollectError("need trajectories >= 1, steps >= 2 and jobs >= 1")
    wanted = list(range(trajectories)) if indices is None else indices
    out = Path(out)
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    (out / "runs").mkdir(exist_ok=True)
    man = _manifest(out, Manifest(robot, kind, float(rate_hz), steps, seed, excitation))
    done = {t.index: t for t in man.trajectories if t.outcome == vocab.FINISHED and t.log and (out / t.log).exists()}
    todo = _scenarios_to_run(out, lambda i: trajectory_scenario(robot, kind, i, seed, steps, rate_hz, excitation),
                             wanted, done)
    # 0..K-1 keeps what it asks for (as before); chosen indices keep everything the folder holds
    records = {i: t for i, t in done.items() if indices is not None or i < trajectories}
    say(f"collect: {robot}, {kind}, {trajectories} trajectories x {steps} steps at {rate_hz:g} Hz "
        f"({sum(1 for i in wanted if i in records)} already there, {len(todo)} to run, {jobs} job(s))")

    t0 = time.monotonic()
    failed = 0

    def finish(i: int, path: Path, digest: str, result: tuple[str | None, str, list[str]]) -> None:
        nonlocal failed
        log, outcome, problems = result
        rel = str(Path(log).resolve().relative_to(out.resolve())) if log else None
        records[i] = TrajectoryRecord(i, str(path.relative_to(out)), digest, rel, outcome, problems)
        if outcome != vocab.FINISHED:
            failed += 1
            say(f"collect: trajectory {i} {outcome}: {'; '.join(problems)[:300]}")
        elif problems:  # made it on a later attempt: worth seeing, since runs should not fail at all
            say(f"collect: trajectory {i} needed {len(problems) + 1} attempts: {'; '.join(problems)[:300]}")
        man.trajectories = [records[k] for k in sorted(records)]
        man.save(out)
        k = sum(1 for j, _, _ in todo if j in records)
        rate = (time.monotonic() - t0) / max(k, 1)
        say(f"collect: {k}/{len(todo)} run ({failed} failed), {rate:.1f} s each, ~{rate * (len(todo) - k) / 60:.1f} min left")

    _run_all(todo, out / "runs", jobs, finish)
    man.trajectories = [records[k] for k in sorted(records)]
    man.save(out)
    if failed:
        raise CollectError(f"{failed} of {len(todo)} trajectories failed; see {out / MANIFEST} and the run folders")
    return man
