"""The planner's domain errors: one base class and a few kinds the wire maps to error codes.

Every error the core raises for bad input is a :class:`ProblemError`; its message is one line that
names the offending field, the same line the CLI prints and the node answers with.
"""

from __future__ import annotations

import itertools
import math
import numbers
import reprlib

MAX_MESSAGE_CHARS = 1000
"""A message (the CLI's line, the wire's error_msg) is one line of at most this many characters,
whatever the input echoed in it."""
SHOWN_CHARACTERS = 40
SHOWN_ITEMS = 5
_SCANNED_ITEMS = 1000

# Bounded repr of anything: a few levels, a few items, short strings, so a huge nested value
# (a YAML alias expansion, a 1e7-element list) costs microseconds to show, never its size.
_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = _REPR.maxfrozenset = 4
_REPR.maxstring = _REPR.maxother = SHOWN_CHARACTERS
_REPR.maxlong = SHOWN_CHARACTERS


def _bounded_text(value: object) -> str:
    if isinstance(value, str):
        return value[: 2 * SHOWN_CHARACTERS]
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 128:
        return f'<an integer of {value.bit_length()} bits>'
    if isinstance(value, (int, float)):
        return str(value)
    try:
        return _REPR.repr(value)
    except ValueError:  # an integer inside too long for str()
        return f'<a {type(value).__name__}>'


def one_line(text: object, limit: int = MAX_MESSAGE_CHARS) -> str:
    """``text`` on one line (runs of whitespace, newlines included, become one space), cut to
    ``limit`` characters ('...' at the cut): messages echo input that can hold anything."""
    text = ' '.join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + '...'


def shown(value: object) -> str:
    """User input as it appears in a message: quoted, on one line, at most 40 characters.

    The input is cut before it is formatted (a string to a few times the shown length, any
    other value through a bounded repr), so showing costs the same for any size of input.
    """
    return one_line(repr(_bounded_text(value)), SHOWN_CHARACTERS)


def shown_list(values) -> str:
    """The first few of ``values``, each :func:`shown`, comma-separated (a bounded number of
    them looked at: the first 1000)."""
    items = sorted(str(v)[: 2 * SHOWN_CHARACTERS] if isinstance(v, str) else shown(v)
                   for v in itertools.islice(values, _SCANNED_ITEMS))
    total = len(values) if hasattr(values, '__len__') else len(items)
    more = f' and {total - SHOWN_ITEMS} more' if total > SHOWN_ITEMS else ''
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


def finite_float(value: object, where: str, error: type[Exception] = SystemDefinitionError
                 ) -> float:
    """A plain number (int of any size, float; not a bool) as a finite float, or ``error``.

    An integer beyond a double's range (a 400-digit literal) is refused in one line rather than
    overflowing; the message shows at most a few dozen characters of the value.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f'{where}: expected a number, got {type(value).__name__}')
    try:
        out = float(value)
    except OverflowError:
        raise error(f"{where}: {shown(value)} is too large (beyond a double's range)") from None
    if not math.isfinite(out):
        raise error(f'{where}: expected a finite number, got {shown(value)}')
    return out
