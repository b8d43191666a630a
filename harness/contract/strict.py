"""The pydantic base every file format of the harness uses: unknown fields are errors, values are frozen,
and no number is NaN or infinite (a ``.inf`` watchdog or torque is a typo, never a setting)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

# The longest time a file may name for a wait, a timeout or an instant: a day. The processes wait with
# threading, queue and time (threading.TIMEOUT_MAX is ~292 years, and a longer timeout is an OverflowError
# in the middle of a run), and a run is at most an hour; a day is a typo's bound, not a test's.
MAX_WAIT_S = 86400.0
MAX_WAIT_MS = MAX_WAIT_S * 1e3


class Strict(BaseModel):
    """A typo in a YAML key must fail loudly, and a validated spec must not change under its users."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
