"""The project's exceptions: one base class whose messages carry their context.

Every error a user can cause (a bad scenario, a bad config, a refused command) is a
`CompanionError` whose message says what, where and why. The CLI prints it without a
traceback and exits non-zero.
"""

from __future__ import annotations


class CompanionError(Exception):
    """Base class of every error the program reports to a user."""


class ScenarioError(CompanionError):
    """A scenario file (or an override) is invalid.

    `file` is the file name (or "<override>"/"<string>"), `path` the dotted key path
    (e.g. "obstacle[2].radius_m"), `reason` what is wrong with it.
    """

    def __init__(self, file: str, path: str, reason: str) -> None:
        self.file = file
        self.path = path
        self.reason = reason
        where = f"{file}: {path}" if path else file
        super().__init__(f"{where}: {reason}")

    def __reduce__(self) -> tuple:
        # pickled with its three fields (a worker process's error reaches its parent)
        return (type(self), (self.file, self.path, self.reason))


class ConfigError(ScenarioError):
    """A field/run config file is invalid (same shape as ScenarioError)."""


class VehicleError(CompanionError):
    """A vehicle refused or failed a step of its bring-up (the reason says which)."""


class BusError(CompanionError):
    """The state bus cannot be used as configured."""
