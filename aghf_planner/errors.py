"""The planner's domain errors: one base class and a few kinds the wire maps to error codes.

Every error the core raises for bad input is a :class:`ProblemError`; its message is one line that
names the offending field, the same line the CLI prints and the node answers with.
"""

from __future__ import annotations

SHOWN_CHARACTERS = 40
SHOWN_ITEMS = 5


def shown(value: object) -> str:
    """User input as it appears in a message: quoted, on one line, at most 40 characters."""
    text = repr(value if isinstance(value, str) else str(value))
    return text if len(text) <= SHOWN_CHARACTERS else text[: SHOWN_CHARACTERS - 3] + '...'


def shown_list(values) -> str:
    """The first few of ``values``, each :func:`shown`, comma-separated."""
    items = sorted(map(str, values))
    more = f' and {len(items) - SHOWN_ITEMS} more' if len(items) > SHOWN_ITEMS else ''
    return ', '.join(shown(v) for v in items[:SHOWN_ITEMS]) + more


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
