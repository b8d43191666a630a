"""The pydantic base every file format of the harness uses: unknown fields are errors, values are frozen."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Strict(BaseModel):
    """A typo in a YAML key must fail loudly, and a validated spec must not change under its users."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class StrictFinite(Strict):
    """``Strict``, and NaN or inf is refused where a number is geometry."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
