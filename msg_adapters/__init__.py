"""msg_adapters: the only code that converts between the planning core and ROS messages.

- :mod:`.request`: PlanMotion request / goal <-> problem mapping (node defaults, limits).
- :mod:`.result`: PlanResult -> answer (Path, ControlTrajectory, numbers), Snapshot -> feedback,
  and messages back to arrays.
- :mod:`.errors`: the one table from core exceptions and plan statuses to wire error codes.
"""

from aghf_planner.errors import MAX_MESSAGE_CHARS, one_line

from .errors import ErrorCode, error_code_for, error_name
from .request import (
    WIRE_SOLVER_KEYS,
    PlanJob,
    RequestDefaults,
    job_from_request,
    problem_mapping,
    request_from_mapping,
)
from .result import (
    arrays_from_path,
    arrays_from_trajectory,
    duration_seconds,
    feedback_from_snapshot,
    fill_answer,
    fill_error,
    path_from_result,
    quaternion_yaw,
    trajectory_from_result,
)

__all__ = [
    'ErrorCode', 'error_code_for', 'error_name',
    'WIRE_SOLVER_KEYS', 'PlanJob', 'RequestDefaults', 'job_from_request',
    'problem_mapping', 'request_from_mapping',
    'MAX_MESSAGE_CHARS', 'arrays_from_path', 'arrays_from_trajectory', 'duration_seconds',
    'feedback_from_snapshot',
    'fill_answer', 'fill_error', 'one_line', 'path_from_result', 'quaternion_yaw',
    'trajectory_from_result',
]
