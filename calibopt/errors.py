"""The error family of calibopt: every user-facing failure is one of these, with a fix.

The CLI prints one line ``calibopt: error: ...`` and exits with :attr:`CalibOptError.exit_code`:
2 for bad input or a failed computation, 3 when the data cannot determine some combinations.
"""

from __future__ import annotations


class CalibOptError(Exception):
    """Base class: a failure the user can act on (the CLI prints it on one line)."""

    exit_code = 2
    #: the cause in one word, where callers tell causes apart (the run report's "why not" column: the results
    #: carry it beside the message, so nothing reads the message); None where there is no such distinction
    reason: str | None = None


class ConfigError(CalibOptError):
    """A study or config file is wrong; names the YAML path and the fix."""

    def __init__(self, path: str, problem: str, fix: str = ""):
        self.path, self.problem, self.fix = path, problem, fix
        super().__init__(f"{path}: {problem}" + (f" ({fix})" if fix else ""))

    def __reduce__(self):  # picklable: errors raised in pool workers reach the parent as themselves
        return (type(self), (self.path, self.problem, self.fix))


class TelemetryError(CalibOptError):
    """A telemetry CSV cannot be used; names the column or row and the fix. ``reason``: :data:`NEEDS_FOUR_POSITION`,
    :data:`NEEDS_ONE_GAIN_SET` or None."""

    def __init__(self, message: str = "", reason: str | None = None):
        self.reason = reason
        super().__init__(message)

    def __reduce__(self):
        return (type(self), (str(self), self.reason))


#: :attr:`TelemetryError.reason`: the paper's closed form needs stops at 0, 90, 180 and 270 deg.
NEEDS_FOUR_POSITION = "needs_four_position"
#: :attr:`TelemetryError.reason`: eq. (14) takes one set of gains for all its stops.
NEEDS_ONE_GAIN_SET = "needs_one_gain_set"
#: :attr:`IdentifiabilityError.reason`.
UNIDENTIFIABLE = "unidentifiable"


class OutputError(CalibOptError):
    """The output folder cannot be written safely."""


class IdentifiabilityError(CalibOptError):
    """The data cannot determine some of the five combinations; ``names`` lists them."""

    exit_code = 3
    reason = UNIDENTIFIABLE

    def __init__(self, message: str, names: list[str]):
        self.names = names
        super().__init__(message)

    def __reduce__(self):
        return (type(self), (str(self), self.names))


class SolverError(CalibOptError):
    """A numerical solver (Clarabel through cvxpy, IPOPT) failed or returned no usable solution."""


class DesignError(CalibOptError):
    """A design cannot be found: an infeasible time budget, or no optimiser start converged."""


class CompileError(CalibOptError):
    """gcc rejected code calibopt generated: a bug in calibopt, never a reason to fall back silently."""


class ResourceError(CalibOptError):
    """A run would need more memory than the limit (or a problem is larger than a compiled solver's sizes): refused
    before it starts."""


class ResultError(CalibOptError):
    """A computation ended but its result is not trustworthy (non-finite values, a fit that failed); exit 4."""

    exit_code = 4
