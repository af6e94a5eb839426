"""The exceptions shoal raises, drawn once.

::

    ShoalError                      base of everything shoal raises on purpose
     ├── LogFormatError             a heartbeat log or table line is malformed
     ├── ConfigError                a scenario / sweep file has a bad parameter
     └── DecodeError                a binary frame cannot be decoded
          ├── ChecksumError         its CRC does not match
          └── AuthenticationError   its keyed tag is wrong, or it is a replay
               ├── ReplayError      a (sender, cycle) already accepted, or older than the replay window
               └── KeyRequiredError tagged frames were read without the swarm key

Each carries the offending input: ``file``, ``line`` and ``field`` where they
are known, so a message can always name where the problem is.  All of them are
also :class:`ValueError` subclasses, since they describe bad values.
"""

from __future__ import annotations

__all__ = [
    "AuthenticationError",
    "ChecksumError",
    "ConfigError",
    "DecodeError",
    "KeyRequiredError",
    "LogFormatError",
    "ReplayError",
    "ShoalError",
]


class ShoalError(ValueError):
    """Base class of every error shoal raises on purpose."""


class LogFormatError(ShoalError):
    """A heartbeat log or a CSV table has a malformed line.

    Parameters
    ----------
    message : str
        What is wrong, with the bad value.
    file : str, optional
        Path of the file.
    line : int, optional
        1-based line number.
    field : str, optional
        The offending field, dotted (``ranges[2].r``).
    """

    def __init__(self, message: str, *, file: str | None = None,
                 line: int | None = None, field: str | None = None):
        self.message = message
        self.file = file
        self.line = line
        self.field = field
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = []
        if self.file is not None:
            where.append(str(self.file))
        if self.line is not None:
            where.append(f"line {self.line}")
        prefix = " ".join(where)
        if self.field:
            prefix = f"{prefix}: {self.field}" if prefix else self.field
        return f"{prefix}: {self.message}" if prefix else self.message


class ConfigError(ShoalError):
    """A configuration file (scenario, sweep) has a bad parameter.

    ``problems`` lists every ``(parameter, message)`` found, not only the first.
    """

    def __init__(self, message: str, *, file: str | None = None,
                 problems: list[tuple[str, str]] | None = None):
        self.file = file
        self.problems = list(problems or [])
        self.message = message
        super().__init__(message)


class DecodeError(ShoalError):
    """A binary heartbeat frame cannot be decoded (truncated, bad field)."""


class ChecksumError(DecodeError):
    """A frame's CRC does not match its contents."""


class AuthenticationError(DecodeError):
    """A frame's keyed tag is wrong (forged, wrong key) or it is a replay."""


class ReplayError(AuthenticationError):
    """A frame repeats a (sender, cycle) already accepted, or is older than the replay window."""


class KeyRequiredError(AuthenticationError):
    """Frames carry an authentication tag and no swarm key was given to check it."""
