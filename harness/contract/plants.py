"""The plants a scenario may name (``plant:``): the process the runner starts for each and what it is.

A plant process is a ``harness.plant.lifecycle.PlantProcess`` served by its module's ``main``; the runner
starts it as ``python -m <module>``. One line here makes the name valid in scenarios, ``hil run --plant``
and suites.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PlantKind:
    module: str  # started as python -m <module>
    arm: bool = False  # drives a real arm: needs --robot-ip, and holds its arm for one run at a time
    batches: bool = False  # in lockstep, what only the log needs goes in signed batches (docs/wire.md)


PLANTS: dict[str, PlantKind] = {
    "sim": PlantKind("plant_sim", batches=True),
    "fr3": PlantKind("fr3_bridge", arm=True),
}  # the plants
