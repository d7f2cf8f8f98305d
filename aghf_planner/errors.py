"""The planner's domain errors: one base class and a few kinds the wire maps to error codes.

Every error the core raises for bad input is a :class:`ProblemError`; its message is one line that
names the offending field, the same line the CLI prints and the node answers with.
"""

from __future__ import annotations


class AghfError(Exception):
    """Base class of every error the planner raises on purpose."""


class ProblemError(AghfError, ValueError):
    """The problem (file, mapping or request) is invalid; the message names the field."""


class UnknownSystemError(ProblemError):
    """The problem names a system that is neither built in nor defined."""


class SystemDefinitionError(ProblemError):
    """A system definition is malformed: wrong shapes, bad names, a singular F-bar."""


class UnsafeExpressionError(SystemDefinitionError):
    """An expression in a system definition uses something outside the whitelist."""


class LimitExceededError(ProblemError):
    """A request is over one of the configured resource limits (grid points, dimension, size)."""
