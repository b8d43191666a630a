"""A data folder's manifest (``collect.json``): which trajectories ``hil collect`` made, from which scenario,
with which outcome, and where their logs are. Written by harness.run.collect, read by the training data
loader (controller.koopman.dataset), so it lives here, below both.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from harness.contract import vocabulary as vocab
from harness.contract.errors import CollectError

MANIFEST = "collect.json"


@dataclass
class TrajectoryRecord:
    index: int
    scenario: str  # path relative to the data folder
    scenario_sha256: str
    log: str | None  # path relative to the data folder
    outcome: str
    problems: list[str] = field(default_factory=list)


@dataclass
class Manifest:
    robot: str
    kind: str
    control_rate_hz: float
    steps: int
    seed: int
    # manifests written before excitation modes existed hold computed-torque data
    excitation: str = "computed_torque"
    trajectories: list[TrajectoryRecord] = field(default_factory=list)

    def save(self, folder: Path) -> None:
        tmp = folder / (MANIFEST + ".tmp")
        tmp.write_text(json.dumps(asdict(self), indent=1))
        tmp.replace(folder / MANIFEST)  # never a half-written manifest

    @staticmethod
    def load(folder: Path) -> "Manifest":
        path = folder / MANIFEST
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise CollectError(f"{folder}: no {MANIFEST}; make the data with: hil collect --out {folder} ...") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise CollectError(f"{path}: unreadable manifest: {exc}") from None
        trajs = [TrajectoryRecord(**t) for t in d.pop("trajectories", [])]
        return Manifest(**d, trajectories=trajs)

    def finished_logs(self, folder: Path) -> list[tuple[Path, str]]:
        """(log path, trajectory name) of every finished trajectory, in index order."""
        return [(folder / t.log, f"traj_{t.index:04d}") for t in self.trajectories if t.outcome == vocab.FINISHED and t.log]
