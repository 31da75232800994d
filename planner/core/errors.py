"""The errors the library raises: one base, :class:`PlannerError`, and one class per kind of failure.

Each class also derives from the builtin exception its callers would expect (``ValueError`` for a bad
value, ``TypeError`` for a bad type, ...), so ``except ValueError`` keeps working while
``except PlannerError`` catches everything the library raises on purpose.
"""

from __future__ import annotations

__all__ = ["PlannerError", "InvalidSetting", "InvalidType", "UnknownName", "MissingFile", "SolverError"]


class PlannerError(Exception):
    """Base of every error the library raises on purpose."""


class InvalidSetting(PlannerError, ValueError):
    """An argument is outside what the concept it configures can mean."""


class InvalidType(PlannerError, TypeError):
    """An argument is not of a type the concept accepts."""


class UnknownName(PlannerError, KeyError):
    """A name (a smoothing method, an experiment, a frame, a parameter) that is not registered."""

    def __str__(self) -> str:  # KeyError quotes its message; this one reads as a sentence
        return str(self.args[0]) if self.args else ""


class MissingFile(PlannerError, FileNotFoundError):
    """A file or folder the call needs is not there."""


class SolverError(PlannerError, RuntimeError):
    """A solver or an external tool failed in a way the caller cannot fix by changing an argument."""
