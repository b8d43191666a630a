"""The joint reference of a run: what the runner hands its processes, as arrays and as a file.

The runner solves the path's IK once (harness.model.reference) and writes the result next to the
scenario copy; plant, controller and bridge read it instead of solving it again, and the log carries
the same bytes as the ``reference.npz`` attachment, so an audit checks every logged Reference against
it. File format: an ``.npz`` with arrays ``t`` (T,), ``q``, ``dq``, ``ddq`` (T, nq) and ``ee`` (T, 3).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_ARRAYS = ("t", "q", "dq", "ddq", "ee")


@dataclass
class JointReference:
    """A reference sampled at `t` (T,): joint q, dq, ddq (T, nq) and the desired end effector (T, 3)."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    ee: np.ndarray


def reference_times(n_steps: int, control_rate_hz: float) -> np.ndarray:
    """One sample per control period, including the last instant of the run."""
    return np.arange(n_steps + 1) / control_rate_hz


def reference_bytes(ref: JointReference) -> bytes:
    """The file's bytes: what the run folder holds and what the log attaches, the same bytes."""
    buf = io.BytesIO()
    np.savez(buf, **{k: getattr(ref, k) for k in _ARRAYS})
    return buf.getvalue()


def read_reference(source: Path | bytes) -> JointReference:
    """A reference from its file, or from the bytes of a log's ``reference.npz`` attachment."""
    with np.load(io.BytesIO(source) if isinstance(source, bytes) else source) as f:
        return JointReference(**{k: f[k] for k in _ARRAYS})
