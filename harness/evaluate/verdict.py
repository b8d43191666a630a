"""What a judged property is (``Check``) and how a run's verdict follows from its checks.

A rule of harness.evaluate.checks passes, fails or is skipped; a criterion (harness.contract.criteria) is
graded SUCCESS, ACCEPTABLE or FAILURE: it passes as SUCCESS or ACCEPTABLE (``acceptable``), fails as
FAILURE, and an ``optional`` one that fails does not fail the run. ``run_verdict`` combines them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Iterable

from enum import StrEnum
from harness.contract.criteria import ACCEPTABLE, FAILURE, SUCCESS, Grade



class Verdict(StrEnum):
    """A rule's, a suite job's or an audit step's verdict (strings: the logs and reports hold the values)."""

    PASS = "pass"
    FAIL = "fail"
    SKIP = "skip"
    ERROR = "error"  # could not be made (a suite job, an audit step)


PASS, FAIL, SKIP, ERROR = Verdict.PASS, Verdict.FAIL, Verdict.SKIP, Verdict.ERROR


class RunVerdict(StrEnum):
    """A run's verdict: its criteria's grade, or ERROR when the harness failed, not the system under test."""

    SUCCESS = "success"
    ACCEPTABLE = "acceptable"
    FAILURE = "failure"
    ERROR = "error"


@dataclass
class Check:
    """One judged property. ``passed``: nothing the run must meet was missed (a skip judged nothing; an
    optional criterion's failure is not the run's)."""

    name: str
    verdict: Verdict
    detail: str
    value: float | int | None = None
    limit: float | int | None = None
    unit: str = ""
    at_s: float | None = None  # run time of the first failure
    where: str | None = None  # what failed first (a seq, an onset)
    optional: bool = False
    acceptable: bool = False  # passed within the acceptable bound only
    expected: str = ""  # a criterion's bounds as written ('<= 5 mm (acceptable <= 10 mm)'); empty for a rule

    @property
    def passed(self) -> bool:
        return self.verdict in (PASS, SKIP) or (self.optional and self.verdict == FAIL)

    @property
    def grade(self) -> Grade | None:
        """SUCCESS, ACCEPTABLE or FAILURE; None for a skip."""
        if self.verdict == SKIP:
            return None
        if self.verdict == PASS:
            return ACCEPTABLE if self.acceptable else SUCCESS
        return FAILURE

    def line(self) -> str:
        word = (self.grade or SKIP).upper() if self.expected else self.verdict.upper()
        if self.optional and self.verdict == FAIL:
            word += " (optional)"
        head = f"{word:4}  {self.name:18}"
        if self.verdict == FAIL and self.at_s is not None:
            return f"{head} first at t={self.at_s:.3f} s, {self.where}: {self.detail}"
        return f"{head} {self.detail}"

    def as_dict(self) -> dict:
        """JSON-ready (NaN and inf as None), with ``passed``, ``grade`` and the printed ``message``."""
        d = {k: _json_number(v) for k, v in asdict(self).items()}
        return {**d, "passed": self.passed, "grade": self.grade, "message": self.line()}


def _json_number(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def run_verdict(checks: Iterable[Check]) -> Grade:
    """FAILURE if a check that must hold failed; ACCEPTABLE if one passed only as acceptable or an optional
    one failed; else SUCCESS."""
    checks = list(checks)
    if any(c.verdict == FAIL and not c.optional for c in checks):
        return FAILURE
    if any(c.verdict == FAIL or c.acceptable for c in checks):
        return ACCEPTABLE
    return SUCCESS


def meets(expect: str, verdict: RunVerdict) -> bool:
    """Whether a run that came to ``verdict`` is what a scenario with ``expect`` asks for."""
    if expect == SUCCESS:
        return verdict in (SUCCESS, ACCEPTABLE)
    return verdict == expect
