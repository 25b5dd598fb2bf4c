"""The error family of calibopt: every user-facing failure is one of these, with a fix.

The CLI prints one line ``calibopt: error: ...`` and exits with :attr:`CalibOptError.exit_code`:
2 for bad input or a failed computation, 3 when the data cannot determine some combinations.
"""

from __future__ import annotations


class CalibOptError(Exception):
    """Base class: a failure the user can act on (the CLI prints it on one line)."""

    exit_code = 2


class ConfigError(CalibOptError):
    """A study or config file is wrong; names the YAML path and the fix."""

    def __init__(self, path: str, problem: str, fix: str = ""):
        self.path, self.problem, self.fix = path, problem, fix
        super().__init__(f"{path}: {problem}" + (f" ({fix})" if fix else ""))

    def __reduce__(self):  # picklable: errors raised in pool workers reach the parent as themselves
        return (type(self), (self.path, self.problem, self.fix))


class TelemetryError(CalibOptError):
    """A telemetry CSV cannot be used; names the column or row and the fix."""


class OutputError(CalibOptError):
    """The output folder cannot be written safely."""


class IdentifiabilityError(CalibOptError):
    """The data cannot determine some of the five combinations; ``names`` lists them."""

    exit_code = 3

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
