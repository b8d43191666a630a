"""The pydantic base every file format of the harness uses: unknown fields are errors, values are frozen,
and no number is NaN or infinite (a ``.inf`` watchdog or torque is a typo, never a setting)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Strict(BaseModel):
    """A typo in a YAML key must fail loudly, and a validated spec must not change under its users."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
