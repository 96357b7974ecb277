"""The one root of every error comanip raises on purpose."""

from __future__ import annotations


class ComanipError(Exception):
    """Root of comanip's errors. The message names the bad value and what would be valid."""


class InvalidInputError(ComanipError, ValueError):
    """A value given by a caller (or read from a file or the network) is not valid."""


class UnknownNameError(ComanipError, KeyError):
    """A name (robot, frame, joint, world) that is not known. The message lists the known ones."""

    def __str__(self) -> str:  # KeyError quotes its argument; keep the message readable.
        return str(self.args[0]) if self.args else ""
