"""String enums for the planner's statuses and failure reasons.

A member of a :class:`StrEnum` *is* its value: it compares and hashes as the
string (``IKReason.OUT_OF_REACH == "out_of_reach"``), ``str()``, ``format()``
and f-strings give the value, and ``json``, ``csv`` and NumPy string arrays
see the plain string. So code that compared or stored the former free strings
keeps working, while new code can test ``reason is IKReason.OUT_OF_REACH`` and
list every possible value (``list(IKReason)``).

(:class:`enum.StrEnum` does the same from Python 3.11; this one also runs on 3.10.)
"""

from __future__ import annotations

import enum


class StrEnum(str, enum.Enum):
    """A ``str`` enum whose members print, format and serialise as their value."""

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


__all__ = ["StrEnum"]
