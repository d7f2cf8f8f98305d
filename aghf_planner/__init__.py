"""aghf_planner: motion planning for affine control systems by the affine geometric heat flow.

The front door is :func:`plan` (a :class:`Problem` in, a :class:`PlanResult` out),
:func:`plan_many` (many problems, in parallel) and :func:`load_problem` (a YAML file, an example
name or a mapping in, a :class:`Problem` out).
Nothing here imports ROS. Names are imported on first use (PEP 562), so that a tool which only
reads results (``aghf_planner.replay``, ``aghf_planner.result``) loads neither sympy nor scipy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Public name -> the module that defines it.
_EXPORTS = {
    'AghfError': 'errors', 'LimitExceededError': 'errors', 'ProblemError': 'errors',
    'SystemDefinitionError': 'errors', 'UnknownSystemError': 'errors',
    'UnsafeExpressionError': 'errors',
    'PlanResult': 'result', 'PlanStatus': 'result', 'Snapshot': 'result',
    'plan': 'planner', 'plan_many': 'batch',
    'EXAMPLES': 'problem', 'Limits': 'problem', 'Problem': 'problem', 'load_problem': 'problem',
    'FlowForm': 'settings', 'SolverSettings': 'settings',
    'BUILTIN_SYSTEMS': 'systems', 'System': 'systems', 'get_system': 'systems',
}

__all__ = sorted(_EXPORTS)
__version__ = '0.1.0'

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from .batch import plan_many  # noqa: F401
    from .errors import (  # noqa: F401
        AghfError,
        LimitExceededError,
        ProblemError,
        SystemDefinitionError,
        UnknownSystemError,
        UnsafeExpressionError,
    )
    from .planner import plan  # noqa: F401
    from .problem import EXAMPLES, Limits, Problem, load_problem  # noqa: F401
    from .result import PlanResult, PlanStatus, Snapshot  # noqa: F401
    from .settings import FlowForm, SolverSettings  # noqa: F401
    from .systems import BUILTIN_SYSTEMS, System, get_system  # noqa: F401


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'.{module}', __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
