"""Core results -> PlanMotion answers, paths, control trajectories and feedback; and back.

``fill_answer`` and ``fill_error`` fill either a service ``Response`` or an action ``Result``
(the two have the same fields). The other way, :func:`arrays_from_trajectory` and
:func:`arrays_from_path` turn the messages back into arrays (for the client and the tests).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import PoseStamped, Quaternion
from nav_msgs.msg import Path

from aghf_interfaces.msg import ControlTrajectory, ControlTrajectoryPoint
from aghf_planner.errors import one_line
from aghf_planner.result import NS, PlanResult, Snapshot

from .errors import ErrorCode, error_code_for
from .obstacles import fill_clearance

INT32_MAX = 2**31 - 1
"""builtin_interfaces Time and Duration hold their seconds in an int32: 2**31 - 1 at most."""


def _time_ns(stamp: Time) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def unstampable(time: np.ndarray, stamp: Time) -> str:
    """Why a plan over ``time`` (true seconds) cannot be stamped from ``stamp``, or ''.

    Every pose's stamp (``stamp`` + t) and every point's ``time_from_start`` must fit the int32
    seconds of builtin_interfaces; past that they would wrap and go backwards.
    """
    if not len(time):
        return ''
    last = float(np.max(time))
    if not math.isfinite(last) or not math.isfinite(float(np.min(time))) or np.min(time) < 0:
        return 'the times of the plan are not finite and non-negative'
    room = min(INT32_MAX, INT32_MAX - int(stamp.sec))
    if last >= room:
        return (f'the terminal time of the plan, T = {last:.4g} s, cannot be stamped (stamps and '
                f'time_from_start hold int32 seconds: at most {room:.4g} s from now); no path '
                f'or trajectory returned; try a smaller terminal_time or initial_scale')
    return ''


def duration_seconds(duration: Duration) -> float:
    """A builtin_interfaces Duration (or Time) in seconds."""
    return duration.sec + duration.nanosec / NS


def quaternion_yaw(q: Quaternion) -> float:
    """The yaw of a rotation (exact for rotations about z)."""
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def _stamps(start_ns: int, time: np.ndarray) -> tuple[list[int], list[int]]:
    """The seconds and nanoseconds of ``start_ns`` + each of ``time`` (s), in integer ns.

    Rounded half to even; the sums stay far inside int64 for any plan :func:`unstampable`
    lets through.
    """
    ns = start_ns + np.rint(np.asarray(time, dtype=float) * NS).astype(np.int64)
    return (ns // NS).tolist(), (ns % NS).tolist()


def path_from_result(result: PlanResult, pose_map: Mapping[str, str], frame_id: str,
                     stamp: Time) -> Path:
    """The integrated states as poses: ``pose_map`` says which states are x, y, z and yaw.

    A state the map does not name is 0 (no yaw: the identity rotation). Each pose is stamped
    ``stamp`` plus its true time. The numbers come from numpy in bulk; each pose is one
    message built with its defaults and filled in (the cheapest way rclpy offers).
    """
    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = stamp
    states = np.asarray(result.states, dtype=float).reshape(len(result.time), -1)
    zeros = np.zeros(len(result.time))

    def column(key: str) -> np.ndarray:
        return states[:, result.state_names.index(pose_map[key])] if key in pose_map else zeros

    half_yaw = column('yaw') / 2
    secs, nanosecs = _stamps(_time_ns(stamp), result.time)
    poses = []
    for sec, nanosec, x, y, z, qz, qw in zip(
            secs, nanosecs, *(column(key).tolist() for key in ('x', 'y', 'z')),
            np.sin(half_yaw).tolist(), np.cos(half_yaw).tolist(), strict=True):
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.header.stamp.sec, pose.header.stamp.nanosec = sec, nanosec
        position, orientation = pose.pose.position, pose.pose.orientation
        position.x, position.y, position.z = x, y, z
        orientation.z, orientation.w = qz, qw
        poses.append(pose)
    path.poses = poses
    return path


def trajectory_from_result(result: PlanResult, frame_id: str, stamp: Time) -> ControlTrajectory:
    """The plan's controls (linear in between samples) and integrated states over time."""
    msg = ControlTrajectory()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.control_names = list(result.control_names)
    msg.state_names = list(result.state_names)
    msg.terminal_time = float(result.terminal_time)
    msg.energy = float(result.energy)
    secs, nanosecs = _stamps(0, result.time)
    points = []
    controls = np.asarray(result.controls, dtype=float).tolist()
    for sec, nanosec, u, x in zip(secs, nanosecs, controls,
                                  np.asarray(result.states, dtype=float).tolist(), strict=True):
        point = ControlTrajectoryPoint(controls=u, states=x)
        point.time_from_start.sec, point.time_from_start.nanosec = sec, nanosec
        points.append(point)
    msg.points = points
    return msg


def fill_answer(answer: Any, result: PlanResult, *, pose_map: Mapping[str, str], frame_id: str,
                stamp: Time, warnings: Iterable[str] = (), recording: str = '') -> Any:
    """Fill a Response or Result from a plan: error code, message, path, controls, numbers.

    ``error_msg`` is empty for a converged plan; otherwise the core's message. Warnings (a
    recording that failed, say) are appended to it, ``; ``-separated; see :func:`one_line`.
    """
    code = error_code_for(result.status)
    notes = [] if result.status == 0 else [result.message]
    refusal = unstampable(result.time, stamp)
    if refusal:
        code, notes = ErrorCode.SOLVER_FAILED, [*notes, refusal]
    answer.error_code = int(code)
    answer.error_msg = one_line('; '.join([*notes, *warnings]))
    answer.terminal_time = float(result.terminal_time)
    answer.energy = float(result.energy)
    answer.endpoint_error = float(result.endpoint_error)
    answer.planning_time = float(result.solve_seconds)
    answer.recording = recording
    fill_clearance(answer, result)
    if len(result.time) and not refusal:
        answer.path = path_from_result(result, pose_map, frame_id, stamp)
        answer.controls = trajectory_from_result(result, frame_id, stamp)
    return answer


def fill_error(answer: Any, error: BaseException | ErrorCode, message: str = '', *,
               planning_time: float = 0.0) -> Any:
    """Fill a Response or Result for a request that was not planned (invalid, busy, ...).

    The numbers are NaN: there is no plan. ``message`` defaults to the exception's text.
    """
    answer.error_code = int(error_code_for(error))
    answer.error_msg = one_line(message or str(error))
    answer.terminal_time = answer.energy = answer.endpoint_error = math.nan
    answer.planning_time = float(planning_time)
    answer.recording = ''
    fill_clearance(answer)
    return answer


def feedback_from_snapshot(snapshot: Snapshot, elapsed: float, feedback_type: type) -> Any:
    """Action feedback for a snapshot: s, the action, the elapsed time and the stage."""
    return feedback_type(s=float(snapshot.s), action_value=float(snapshot.action),
                         elapsed=float(elapsed), stage=int(snapshot.stage),
                         penalty=float(snapshot.penalty), grid_points=len(snapshot.time),
                         endpoint_error=float(snapshot.endpoint_error))


def arrays_from_trajectory(msg: ControlTrajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(time (K,), controls (K x m), states (K x n))`` of a ControlTrajectory."""
    m, n = len(msg.control_names), len(msg.state_names)
    time = np.array([duration_seconds(p.time_from_start) for p in msg.points])
    controls = np.array([list(p.controls) for p in msg.points], dtype=float).reshape(-1, m)
    states = np.array([list(p.states) for p in msg.points], dtype=float).reshape(-1, n)
    return time, controls, states


def arrays_from_path(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(time since the path's stamp (K,), positions (K x 3), yaw (K,))`` of a Path."""
    start = _time_ns(path.header.stamp)
    time = np.array([(_time_ns(p.header.stamp) - start) / NS for p in path.poses])
    positions = np.array(
        [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses],
        dtype=float,
    ).reshape(-1, 3)
    yaw = np.array([quaternion_yaw(p.pose.orientation) for p in path.poses])
    return time, positions, yaw
