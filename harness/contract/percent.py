"""Sizes given as a share of the arm's own ("4%"): one scenario file fits an arm of any size.

A figure's ``c: 4%`` is 4 % of the arm's reach (harness.model.ik.arm_reach); a joint torque's ``torque: 20%``
is 20 % of the arm's smallest joint torque limit, on every joint. Resolved where the arm is known (the IK, the
plant's physics, the feasibility check), so the file keeps what its author wrote.
"""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import StringConstraints

PATTERN = r"^[0-9]+(\.[0-9]+)?%$"
Percent = Annotated[str, StringConstraints(pattern=PATTERN)]


def check_share(value, what: str):
    """A field's before-validator: a string must be a percentage ("20%"), said in one line naming ``what`` it
    is a share of (the union's own errors list every member's)."""
    if isinstance(value, str) and not re.match(PATTERN, value):
        raise ValueError(f"{value!r} is neither a number nor a share such as 20% (of {what})")
    return value


def share_of(value: float | str, whole: float) -> float:
    """``value`` itself, or its percentage of ``whole`` ("20%" of 12 is 2.4)."""
    if isinstance(value, str):
        return float(value[:-1]) / 100.0 * whole
    return float(value)
