"""aghf_planner: motion planning for affine control systems by the affine geometric heat flow.

The front door is :func:`plan` (a :class:`Problem` in, a :class:`PlanResult` out) and
:func:`load_problem` (a YAML file, an example name or a mapping in, a :class:`Problem` out).
Nothing here imports ROS.
"""

from .errors import (
    AghfError,
    LimitExceededError,
    ProblemError,
    SystemDefinitionError,
    UnknownSystemError,
    UnsafeExpressionError,
)
from .planner import PlanResult, PlanStatus, Snapshot, plan
from .problem import EXAMPLES, Limits, Problem, load_problem
from .settings import FlowForm, SolverSettings
from .systems import BUILTIN_SYSTEMS, System, get_system

__all__ = [
    'AghfError', 'LimitExceededError', 'ProblemError', 'SystemDefinitionError',
    'UnknownSystemError', 'UnsafeExpressionError', 'PlanResult', 'PlanStatus', 'Snapshot',
    'plan', 'EXAMPLES', 'Limits', 'Problem', 'SolverSettings', 'load_problem',
    'BUILTIN_SYSTEMS', 'System', 'get_system', 'FlowForm',
]
__version__ = '0.1.0'
