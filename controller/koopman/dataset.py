"""Run logs -> per-trajectory snapshot data (X, Y, U), split by trajectory, with a hash.

Which torque is "the input": the plant's state k+1 carries, in ``effort``, the
torque that was in force during the period [t_k, t_{k+1}) after clamping (and
after an actuator fault, if a scenario had one). That is what moved the arm, so
it is U_k; the command the controller sent is not (it may have been clamped).
It is one value over the whole period only when the command answering state k
took effect at t_k: the plant's Status records (applied_state_seq,
applied_at_ns) say so, and a log where they do not (latency, drops) is refused.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract.errors import CollectError, LogError, ModelError
from harness.log.manifest import MANIFEST, Manifest
from harness.log.reader import read_log


class DatasetError(ModelError):
    """Data that cannot be used for training, with the file and the reason."""


@dataclass
class Trajectory:
    """One run: states at the control instants and the torque in force after each."""

    name: str
    q: np.ndarray  # (T, n)
    dq: np.ndarray  # (T, n)
    u: np.ndarray  # (T-1, n): torque in force over [t_k, t_k+1)


@dataclass
class Dataset:
    robot: str | dict  # the robot spec the runs were made with (harness.contract.robot_file): load_robot takes it
    dt: float
    trajectories: list[Trajectory]
    data_hash: str

    def subset(self, idx) -> "Dataset":
        trajs = [self.trajectories[i] for i in idx]
        return Dataset(self.robot, self.dt, trajs, hash_trajectories(self.robot, self.dt, trajs))


@dataclass
class Split:
    train: list[int]
    val: list[int]
    test: list[int]


def hash_trajectories(robot: str | dict, dt: float, trajs: list[Trajectory]) -> str:
    h = hashlib.sha256(f"{json.dumps(robot, sort_keys=True)}|{dt!r}|{len(trajs)}".encode())
    for t in trajs:
        for a in (t.q, t.dq, t.u):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def load_trajectory(path: Path, name: str | None = None) -> tuple[str | dict, float, Trajectory]:
    """(robot, dt, trajectory) from one run log; refuses gaps and mistimed commands."""
    try:
        log = read_log(path)
    except LogError as exc:
        raise DatasetError(str(exc)) from None
    s = log.states
    if len(s) < 2:
        raise DatasetError(f"{path}: {len(s)} states; a trajectory needs at least 2")
    if not np.array_equal(s.seq, np.arange(len(s))):
        raise DatasetError(f"{path}: state sequence numbers are not 0..{len(s) - 1} without gaps (dropped states?)")
    periods = np.unique(np.diff(s.stamp_ns))
    if periods.size != 1 or periods[0] <= 0:
        raise DatasetError(f"{path}: states are not evenly spaced in time (periods {periods[:5].tolist()} ns)")
    period = int(periods[0])
    applied = {st.status.applied_state_seq: st.status.applied_at_ns for st in log.statuses
               if st.status.node == vocab.PLANT and st.status.applied_state_seq >= 0}
    late = [k for k in range(len(s) - 1) if applied.get(k) != int(s.stamp_ns[k])]
    if late:
        k = late[0]
        raise DatasetError(f"{path}: the command answering state {k} took effect at {applied.get(k)} ns, not at the "
                           f"state's instant {int(s.stamp_ns[k])} ns ({len(late)} such periods): the torque over a "
                           "period is not one value; collect data without latency or drops")
    try:  # the spec as the scenario gave it (a name, a file, a mapping), not the label the summary shows
        robot = json.loads(log.metadata["scenario"]["effective"])["robot"]
    except (KeyError, TypeError, json.JSONDecodeError):
        robot = log.metadata.get("run", {}).get("robot")
    if not robot:
        raise DatasetError(f"{path}: no robot in the log's run metadata")
    return robot, period / 1e9, Trajectory(name or path.parent.name, s.q.copy(), s.dq.copy(), s.effort[1:].copy())


def load_folder(folder: str | Path) -> Dataset:
    """Every trajectory of a ``hil collect`` folder (its manifest order), or every run.mcap under it."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such data folder")
    if (folder / MANIFEST).exists():
        try:
            paths = Manifest.load(folder).finished_logs(folder)
        except CollectError as exc:
            raise DatasetError(str(exc)) from None
    else:
        paths = [(p, p.parent.name) for p in sorted(folder.rglob("run.mcap"))]
    if not paths:
        raise DatasetError(f"{folder}: no finished trajectories (run hil collect --out {folder} first)")
    robots, dts, trajs = {}, set(), []
    for p, name in paths:
        robot, dt, traj = load_trajectory(p, name)
        robots[json.dumps(robot, sort_keys=True)] = robot
        dts.add(round(dt, 12))
        trajs.append(traj)
    if len(robots) > 1 or len(dts) > 1:
        raise DatasetError(f"{folder}: mixes robots {sorted(robots)} / control periods {sorted(dts)} s")
    robot, dt = robots.popitem()[1], dts.pop()
    return Dataset(robot, dt, trajs, hash_trajectories(robot, dt, trajs))


def split_by_trajectory(n: int, val_fraction: float = 0.15, test_fraction: float = 0.15, seed: int = 0) -> Split:
    """A seeded shuffle of whole trajectories: no snapshot of a test run is ever seen in training."""
    if n < 3:
        raise DatasetError(f"{n} trajectories: need at least 3 (train, validation, test)")
    perm = np.random.default_rng(seed).permutation(n).tolist()
    n_test = max(1, int(round(test_fraction * n)))
    n_val = max(1, int(round(val_fraction * n)))
    if n_test + n_val >= n:
        raise DatasetError(f"{n} trajectories cannot hold {n_val} validation + {n_test} test + some training ones")
    return Split(train=sorted(perm[n_test + n_val:]), val=sorted(perm[n_test:n_test + n_val]), test=sorted(perm[:n_test]))
