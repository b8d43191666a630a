"""One root for every error the harness raises on purpose, and what each means for the exit status.

Exit statuses, the same from every entry point (``hil``, the node processes, the suite worker):

- 0: the run (or the checks, or the audit) passed: it came to what its scenario expects (``expect``,
  SUCCESS or ACCEPTABLE by default);
- 1: the system under test failed: a check or criterion failed, the controller crashed, or the run did
  not come to what the scenario expects (``CHECK_FAILED``; not an exception: a verdict);
- 2: the harness could not make the run or failed in it: bad input, an unreadable file, an unusable
  log, a process that would not start, a plant or recorder that failed mid-run (harness.evaluate.
  results.harness_problems). Every ``HilError`` maps to 2 and its message is what the user sees: it names the
  file, the field and the reason, so no traceback is printed for it;
- 128 + N: stopped by signal N (SIGINT 130, SIGTERM 143), in order: processes ended, the log closed
  and sealed with outcome ``interrupted``, the summary printed.

The subclasses keep their historical standard bases (``ValueError``, ``RuntimeError``) so code that
catches those keeps working.
"""

from __future__ import annotations

PASSED = 0
CHECK_FAILED = 1
NOT_MADE = 2


class HilError(Exception):
    """An error the harness expected and can explain; its message is for the user."""

    exit_status = NOT_MADE


class ScenarioError(HilError, ValueError):
    """A scenario file that cannot be used, with the file, the field and the reason."""


class PathError(ScenarioError):
    """A path the robot cannot follow: out of reach, beyond joint limits or too fast."""


class WireError(HilError, ValueError):
    """A payload that does not decode as the expected message."""


class ConfigError(HilError, ValueError):
    """A configuration file (Zenoh, rules, baseline) that is missing or does not parse."""


class LogError(HilError, ValueError):
    """A file that cannot be read as a run log; the message names the file and what to do."""


class RecorderError(HilError, RuntimeError):
    """The recorder could not write its file (disk full, bad path, ...)."""


class RunError(HilError, RuntimeError):
    """A run that could not be carried out (as opposed to one that ran and failed its checks)."""


class Interrupted(HilError):
    """SIGINT or SIGTERM before a run started: nothing moved; exit 128 + the signal, like a shell."""

    def __init__(self, message: str, signum: int = 2) -> None:
        super().__init__(message)
        self.exit_status = 128 + signum


class SuiteError(HilError, ValueError):
    """A suite file that cannot be used; the message names the file and the entry."""


class ClusterError(HilError, RuntimeError):
    """The Dask scheduler of ``hil suite --cluster`` cannot be reached, or went away during the suite."""


class SearchError(HilError, ValueError):
    """A ``hil search`` request that cannot be searched: the message names the flag and why."""


class CollectError(HilError, RuntimeError):
    """A data folder that cannot be (re)used, or a collection run that could not be made."""


class RobotError(HilError, ValueError):
    """A robot description (URDF, MJCF, robot mapping) that cannot be used; names the file and the element."""


class ModelError(HilError, ValueError):
    """A learned model or data set that cannot be used (missing, wrong format, wrong robot)."""


def exit_status(exc: BaseException) -> int:
    """The exit status an entry point returns for ``exc``; anything not a HilError is a bug (2, with traceback)."""
    return exc.exit_status if isinstance(exc, HilError) else NOT_MADE
