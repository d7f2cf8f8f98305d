"""Core results -> PlanMotion answers, paths, control trajectories and feedback; and back.

``fill_answer`` and ``fill_error`` fill either a service ``Response`` or an action ``Result``
(the two have the same fields). The other way, :func:`arrays_from_trajectory` and
:func:`arrays_from_path` turn the messages back into arrays (for the client and the tests).
"""

from __future__ import annotations

import array
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Path
from std_msgs.msg import Header

from aghf_interfaces.msg import ControlTrajectory, ControlTrajectoryPoint
from aghf_planner.errors import one_line
from aghf_planner.poses import offsets_ns, pose_arrays, pose_index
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


def _generated(*classes: type) -> bool:
    """Whether each message class has rosidl_generator_py's layout: one slot ``_<field>`` per
    field, in order, then ``_check_fields`` (Jazzy's), which is what :func:`_poses_direct` and
    :func:`_points_direct` write."""
    return all(list(getattr(cls, '__slots__', ())) == [
        *(f'_{name}' for name in cls.get_fields_and_field_types()), '_check_fields']
        for cls in classes)


_DIRECT = _generated(Time, Duration, Header, Point, Quaternion, Pose, PoseStamped,
                     ControlTrajectoryPoint)
"""The answer's many small messages are built slot by slot (0.8 -> 0.15 ms for 100 poses and
points) when their classes have the generated layout; else through their constructors."""
_CHECK_FIELDS = Time()._check_fields if _DIRECT else False  # what a constructor would set


def _poses_direct(secs: list[int], nanosecs: list[int], frame_id: str,
                  rows: list[list[float]]) -> list[PoseStamped]:
    """PoseStamped messages from (x, y, z, qx, qy, qz, qw) rows, written slot by slot: the
    values a constructor and the setters would store, with none of their defaults built and
    thrown away."""
    new, check, poses = object.__new__, _CHECK_FIELDS, []
    for sec, nanosec, (x, y, z, qx, qy, qz, qw) in zip(secs, nanosecs, rows, strict=True):
        stamp = new(Time)
        stamp._sec, stamp._nanosec, stamp._check_fields = sec, nanosec, check
        header = new(Header)
        header._stamp, header._frame_id, header._check_fields = stamp, frame_id, check
        position = new(Point)
        position._x, position._y, position._z, position._check_fields = x, y, z, check
        orientation = new(Quaternion)
        orientation._x, orientation._y, orientation._z, orientation._w = qx, qy, qz, qw
        orientation._check_fields = check
        pose = new(Pose)
        pose._position, pose._orientation, pose._check_fields = position, orientation, check
        stamped = new(PoseStamped)
        stamped._header, stamped._pose, stamped._check_fields = header, pose, check
        poses.append(stamped)
    return poses


def _poses_public(secs: list[int], nanosecs: list[int], frame_id: str,
                  rows: list[list[float]]) -> list[PoseStamped]:
    """The same messages through their constructors and setters."""
    poses = []
    for sec, nanosec, (x, y, z, qx, qy, qz, qw) in zip(secs, nanosecs, rows, strict=True):
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.header.stamp.sec, pose.header.stamp.nanosec = sec, nanosec
        position, orientation = pose.pose.position, pose.pose.orientation
        position.x, position.y, position.z = x, y, z
        orientation.x, orientation.y, orientation.z, orientation.w = qx, qy, qz, qw
        poses.append(pose)
    return poses


def _points_direct(secs: list[int], nanosecs: list[int], controls: list[list[float]],
                   states: list[list[float]]) -> list[ControlTrajectoryPoint]:
    """ControlTrajectoryPoint messages written slot by slot (see :func:`_poses_direct`)."""
    new, check, points = object.__new__, _CHECK_FIELDS, []
    for sec, nanosec, u, x in zip(secs, nanosecs, controls, states, strict=True):
        offset = new(Duration)
        offset._sec, offset._nanosec, offset._check_fields = sec, nanosec, check
        point = new(ControlTrajectoryPoint)
        point._time_from_start, point._check_fields = offset, check
        point._controls, point._states = array.array('d', u), array.array('d', x)
        points.append(point)
    return points


def _points_public(secs: list[int], nanosecs: list[int], controls: list[list[float]],
                   states: list[list[float]]) -> list[ControlTrajectoryPoint]:
    """The same messages through their constructors and setters."""
    points = []
    for sec, nanosec, u, x in zip(secs, nanosecs, controls, states, strict=True):
        point = ControlTrajectoryPoint(controls=u, states=x)
        point.time_from_start.sec, point.time_from_start.nanosec = sec, nanosec
        points.append(point)
    return points


_POSES, _POINTS = (_poses_direct, _points_direct) if _DIRECT else (_poses_public, _points_public)


def _stamps(start_ns: int, offsets: np.ndarray) -> tuple[list[int], list[int]]:
    """The seconds and nanoseconds of ``start_ns`` + each of ``offsets`` (integer ns, from
    :func:`offsets_ns`: rounded half to even); the sums stay far inside int64 for any plan
    :func:`unstampable` lets through."""
    ns = start_ns + offsets
    return (ns // NS).tolist(), (ns % NS).tolist()


def path_from_result(result: PlanResult, pose_map: Mapping[str, str], frame_id: str,
                     stamp: Time) -> Path:
    """The integrated states as poses: ``pose_map`` says which states are x, y, z and yaw.

    A state the map does not name is 0 (no yaw: the identity rotation). Each pose is stamped
    ``stamp`` plus its true time. The numbers come from numpy in bulk.
    """
    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = stamp
    states = np.asarray(result.states, dtype=float).reshape(len(result.time),
                                                             len(result.state_names))
    offsets, rows = pose_arrays(result.time, states, pose_index(pose_map, result.state_names))
    path.poses = _POSES(*_stamps(_time_ns(stamp), offsets), frame_id, rows.tolist())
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
    K = len(result.time)
    m, n = len(result.control_names), len(result.state_names)
    msg.points = _POINTS(*_stamps(0, offsets_ns(result.time)),
                         np.asarray(result.controls, dtype=float).reshape(K, m).tolist(),
                         np.asarray(result.states, dtype=float).reshape(K, n).tolist())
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
