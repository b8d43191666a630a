"""Path specs: the scenario's ``path:`` field, a union on ``kind``. Plain data; the IK is harness.model.ik.

End-effector figures (``hypotrochoid``, ``petal``, ``tricuspid``, ``helix``) of size ``c`` (m), one loop every
``period_s``, in ``plane`` through ``centre`` (default: the end effector at the robot's home pose); ``hold``
stays at the start pose; ``joint_sine`` moves each joint sinusoidally about the start pose. The closed forms
are in harness.model.ik.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

import numpy as np
from pydantic import Field, TypeAdapter, field_validator

from harness.contract.percent import Percent, check_share, share_of
from harness.contract.strict import Strict


class _Figure(Strict):
    c: float | Percent = Field(0.05, description="figure size, m (the figure spans about 2c..3c around the centre), "
                               "or a share of the arm's reach: 4%")
    period_s: float = Field(10.0, gt=0, description="time for one loop, s")
    centre: tuple[float, float, float] | None = Field(
        None, description="figure centre in the world frame, m; default: the end effector at the robot's home pose"
    )
    plane: Literal["xy", "xz", "yz"] = Field("xy", description="plane of the figure; the helix rises along its normal")

    @field_validator("c", mode="before")
    @classmethod
    def _c_share(cls, v):
        return check_share(v, "the arm's reach")

    @field_validator("c")
    @classmethod
    def _c(cls, v):
        if not isinstance(v, str) and not v > 0:
            raise ValueError(f"figure size {v} m must be positive")
        if isinstance(v, str) and not share_of(v, 1.0) > 0:
            raise ValueError(f"figure size {v} of the reach must be positive")
        return v

    def size(self, reach_m: float) -> float:
        """c in metres for an arm of this reach."""
        return share_of(self.c, reach_m)


class Hypotrochoid(_Figure):
    kind: Literal["hypotrochoid"] = "hypotrochoid"


class Petal(_Figure):
    kind: Literal["petal"] = "petal"


class Tricuspid(_Figure):
    kind: Literal["tricuspid"] = "tricuspid"


class Helix(_Figure):
    kind: Literal["helix"] = "helix"
    pitch: float = Field(0.05, description="rise along the plane's normal per loop, m (negative: descend)")


class Hold(Strict):
    kind: Literal["hold"] = "hold"


class JointSine(Strict):
    kind: Literal["joint_sine"] = "joint_sine"
    amp: float | list[float] = Field(0.2, description="amplitude, rad: one for all joints or one per joint")
    freq_hz: float | list[float] = Field(0.2, description="frequency, Hz: one for all joints or one per joint")
    ramp_s: float = Field(0.0, ge=0, le=3600, description="the amplitude grows from 0 over this long (a quintic smoothstep), "
                          "so the motion starts at rest; 0: at full amplitude from the start")

    @field_validator("amp")
    @classmethod
    def _amp(cls, v):
        if any(a < 0 for a in np.atleast_1d(v)):
            raise ValueError("amplitudes must be >= 0")
        return v

    @field_validator("freq_hz")
    @classmethod
    def _freq(cls, v):
        if any(f <= 0 for f in np.atleast_1d(v)):
            raise ValueError("frequencies must be > 0")
        return v


EEPathSpec = Union[Hypotrochoid, Petal, Tricuspid, Helix]
PathSpec = Annotated[Union[Hypotrochoid, Petal, Tricuspid, Helix, Hold, JointSine], Field(discriminator="kind")]
_ADAPTER: TypeAdapter = TypeAdapter(PathSpec)


def parse_path(data: dict) -> Hypotrochoid | Petal | Tricuspid | Helix | Hold | JointSine:
    """Validate a `path:` mapping (raises pydantic.ValidationError)."""
    return _ADAPTER.validate_python(data)
