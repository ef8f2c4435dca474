"""The one exceptions module of zendyn: every error a user can cause is a `ZendynError`."""

from __future__ import annotations

__all__ = [
    "InputError",
    "MalformedPayloadError",
    "RobotError",
    "RunError",
    "ScenarioError",
    "ZendynError",
]


class ZendynError(Exception):
    """Base of all zendyn errors; the CLI prints it as one line on stderr and exits 2."""


class RobotError(ZendynError):
    """A robot description that zendyn cannot load: missing, malformed or unsupported."""


class InputError(ZendynError):
    """A value at an API or CLI boundary with the wrong shape, type or a non-finite entry."""


class MalformedPayloadError(ZendynError):
    """A message on a run's key that does not follow the wire format its key expects."""


class RunError(ZendynError):
    """A run that cannot start or complete: no workers, a timeout, a lost worker."""


class ScenarioError(ZendynError):
    """A scenario file that does not follow the format (exit code 2)."""
