"""The error family of calibopt: every user-facing failure is one of these, with a fix."""

from __future__ import annotations


class CalibOptError(Exception):
    """Base class: a failure the user can act on (the CLI prints it on one line, exit 2)."""


class ConfigError(CalibOptError):
    """A study or config file is wrong; names the YAML path and the fix."""

    def __init__(self, path: str, problem: str, fix: str = ""):
        self.path, self.problem, self.fix = path, problem, fix
        super().__init__(f"{path}: {problem}" + (f" ({fix})" if fix else ""))


class TelemetryError(CalibOptError):
    """A telemetry CSV cannot be used; names the column or row and the fix."""


class OutputError(CalibOptError):
    """The output folder cannot be written safely."""


class IdentifiabilityError(CalibOptError):
    """The data cannot determine some of the five combinations; ``names`` lists them."""

    def __init__(self, message: str, names: list[str]):
        self.names = names
        super().__init__(message)
