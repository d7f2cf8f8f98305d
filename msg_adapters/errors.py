"""The one table from the core's errors and plan statuses to the wire's error codes.

The service and the action answer with the same codes (``PlanMotion.Response`` and
``PlanMotion.Result`` define the same constants); :func:`error_code_for` is the only place that
decides which one a failure gets.
"""

from __future__ import annotations

import enum

from aghf_interfaces.srv import PlanMotion
from aghf_planner.errors import (
    LimitExceededError,
    ProblemError,
    SystemDefinitionError,
    UnknownSystemError,
)
from aghf_planner.result import PlanStatus

_NAMES = (
    'NONE', 'INVALID_REQUEST', 'UNKNOWN_SYSTEM', 'INVALID_SYSTEM', 'SOLVER_FAILED', 'TIMEOUT',
    'CANCELLED', 'BUSY', 'NOT_CONVERGED',
)
# The numbers come from the interface definition, so they cannot drift from it.
ErrorCode = enum.IntEnum(
    'ErrorCode', {name: getattr(PlanMotion.Response, name) for name in _NAMES}
)
ErrorCode.__doc__ = 'The error_code constants of the PlanMotion service and action.'

# Looked up along the exception's MRO, so the most specific class wins
# (UnsafeExpressionError is a SystemDefinitionError, every one of them a ProblemError).
_EXCEPTION_CODES = {
    UnknownSystemError: ErrorCode.UNKNOWN_SYSTEM,
    SystemDefinitionError: ErrorCode.INVALID_SYSTEM,
    LimitExceededError: ErrorCode.INVALID_REQUEST,
    ProblemError: ErrorCode.INVALID_REQUEST,
}

_STATUS_CODES = {
    PlanStatus.CONVERGED: ErrorCode.NONE,
    PlanStatus.MAX_S_REACHED: ErrorCode.NONE,
    PlanStatus.CANCELLED: ErrorCode.CANCELLED,
    PlanStatus.TIMEOUT: ErrorCode.TIMEOUT,
    PlanStatus.INVALID_PROBLEM: ErrorCode.INVALID_REQUEST,
    PlanStatus.INVALID_SYSTEM: ErrorCode.INVALID_SYSTEM,
    PlanStatus.DIVERGED: ErrorCode.SOLVER_FAILED,
    PlanStatus.ENDPOINT_MISSED: ErrorCode.NOT_CONVERGED,
    PlanStatus.INTERNAL_ERROR: ErrorCode.SOLVER_FAILED,
}


def error_code_for(what: BaseException | PlanStatus | ErrorCode) -> ErrorCode:
    """The wire error code of an exception, a core PlanStatus, or an ErrorCode (as is).

    An exception that is none of the core's domain errors is an internal failure:
    SOLVER_FAILED.
    """
    if isinstance(what, ErrorCode):
        return what
    if isinstance(what, PlanStatus):
        return _STATUS_CODES[what]
    if isinstance(what, BaseException):
        for cls in type(what).__mro__:
            if cls in _EXCEPTION_CODES:
                return _EXCEPTION_CODES[cls]
        return ErrorCode.SOLVER_FAILED
    raise TypeError(f'no error code for {what!r}')


def error_name(code: int) -> str:
    """The constant's name of a wire error code (``'UNKNOWN(<n>)'`` for a number not defined)."""
    try:
        return ErrorCode(code).name
    except ValueError:
        return f'UNKNOWN({code})'
