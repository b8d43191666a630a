"""The words on the wire besides the message layouts: who speaks, lifecycle states, event kinds, severities,
and the plant's final status record.

Every process and every reader of a log takes these names from here; a string written out by hand
elsewhere is a bug waiting for a rename.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from enum import StrEnum
from typing import Any


class Clock(StrEnum):
    """A run's clock: plant time, each state waiting for its answer, or the wall clock, never waiting."""

    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


class Outcome(StrEnum):
    """How a run ended: the plant's last word (finished, aborted), a run the harness could not supervise to an
    end (failed), or one stopped by a signal to the runner (interrupted)."""

    FINISHED = "finished"
    ABORTED = "aborted"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


# ---------------------------------------------------------------- nodes (Status.node, Event.source)

PLANT = "plant"  # plant_sim or fr3_bridge: both speak as the plant
CONTROLLER = "controller"
RUNNER = "runner"
NODES = (PLANT, CONTROLLER)  # the processes a run starts (the runner is the harness itself)

# ---------------------------------------------------------------- lifecycle (Status.state)

READY = "ready"  # detail: the peers heard so far, comma-separated
START = "start"  # runner -> all
RUNNING = "running"  # plant: a newly applied command (applied_* fields)
FINISHED = Outcome.FINISHED  # plant: the run's end, detail = FinalStatus JSON
ABORTED = Outcome.ABORTED  # plant: ended early, detail = FinalStatus JSON (or the reason, before it could run)
STOP = "stop"  # runner -> all
ENDED = (FINISHED, ABORTED)
INTERRUPTED = Outcome.INTERRUPTED  # a run's outcome (never a plant state): stopped by a signal to the runner
REFUSED = "refused"  # a suite job the harness refused to make, as its scenario expects (expect: error)

# ---------------------------------------------------------------- severities (Event.severity)

INFO = "info"
WARN = "warn"
ERROR = "error"  # fails a run unless the scenario's checks allow error events
SEVERITIES = (INFO, WARN, ERROR)

# ---------------------------------------------------------------- event kinds (Event.kind)

# plant side (plant_sim and fr3_bridge)
DISTURBANCE_ONSET = "disturbance_onset"  # detail: the disturbance kind
TORQUE_CLAMPED = "torque_clamped"
COMMAND_REJECTED = "command_rejected"  # authentic but unusable (stale state, wrong length, non-finite)
COMMAND_UNAUTHENTICATED = "command_unauthenticated"  # not signed with the run key: not the run's controller
CONTROLLER_TIMEOUT = "controller_timeout"  # lockstep: no answer within lockstep_timeout_s
WATCHDOG = "watchdog"  # no fresh command within watchdog_ms (lockstep: no usable one): the arm stopped
ANSWER_REFUSED = "answer_refused"  # lockstep: a state's answer was unusable: its control period in the damped hold
PLANT_STALL = "plant_stall"  # the plant's own loop fell behind the wall clock: warn when short, error past the watchdog
CRITERION_FAILED = "criterion_failed"  # a terminate_on_failure criterion failed: arm stopped; detail "<name>: ..."
# fr3_bridge only
START_MOVE = "start_move"
START_POSE_REACHED = "start_pose_reached"
START_MOVE_FAILED = "start_move_failed"
TORQUE_RATE_LIMITED = "torque_rate_limited"
JOINT_LIMIT_GUARD = "joint_limit_guard"
JOINT_LIMIT = "joint_limit"
MOTION_FINISHED = "motion_finished"
LIBFRANKA_ERROR = "libfranka_error"
ERROR_RECOVERY = "error_recovery"
ROBOT_UNREACHABLE = "robot_unreachable"
SCENARIO_IGNORED = "scenario_ignored"
# controller side
STATE_REJECTED = "state_rejected"
STATE_UNAUTHENTICATED = "state_unauthenticated"  # a state without the run key's MAC: not from the run's plant
STATE_NONFINITE = "state_nonfinite"
SOLVER_FALLBACK = "solver_fallback"


# ---------------------------------------------------------------- the plant's final status


@dataclass
class FinalStatus:
    """What the plant counted over the run; the JSON ``detail`` of its finished/aborted Status.

    ``extra`` holds what one kind of plant adds (the bridge's loop timing, a watchdog's silence);
    on the wire those keys sit beside the counters, flat.
    """

    states_dropped: int = 0  # injected on purpose (plant_sim jitter)
    commands_dropped: int = 0  # injected on purpose
    commands_rejected: int = 0  # undecodable, stale or unknown state, wrong length, non-finite
    commands_unauthenticated: int = 0  # without this run's MAC
    commands_applied: int = 0
    commands_pending: int = -1  # received but not yet in force when the run ended (-1: not reported)
    clamped_steps: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        counts = {k: v for k, v in asdict(self).items() if k != "extra"}
        return json.dumps({**counts, **self.extra})

    @classmethod
    def from_json(cls, text: str) -> "FinalStatus | None":
        """The record in a Status detail, or None when the detail is not one (an early abort's reason)."""
        try:
            d = json.loads(text)
        except ValueError:
            return None
        if not isinstance(d, dict):
            return None
        names = {f.name for f in fields(cls)} - {"extra"}
        return cls(**{k: int(d[k]) for k in names if k in d}, extra={k: v for k, v in d.items() if k not in names})
