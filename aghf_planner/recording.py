"""MCAP recordings of the heat flow: the curve x(., s) as it deforms, then the plan.

A recording follows MCAP's ``ros2`` profile: ``cdr`` messages with ``ros2msg`` schemas embedded
(our own types too), so Foxglove, ``ros2 bag play``, rosbags and ``aghf-replay`` read it with no
ROS install. This module does not import rclpy or any ROS message package (it is part of the
core); it needs the ``mcap`` and ``mcap-ros2-support`` packages (the ``mcap`` extra).

Topics (see the README, "Recording the heat flow"):

=========================  ================================  ===========================
topic                      type                              when
=========================  ================================  ===========================
``/aghf/problem``          std_msgs/msg/String (JSON)        at open
``/aghf/curve``            nav_msgs/msg/Path                 each snapshot
``/aghf/snapshot``         aghf_interfaces/msg/FlowSnapshot  each snapshot
``/aghf/plan/path``        nav_msgs/msg/Path                 at finish (a plan exists)
``/aghf/plan/controls``    aghf_interfaces/msg/ControlTraj.  at finish (a plan exists)
``/aghf/plan/summary``     std_msgs/msg/String (JSON)        at finish
=========================  ================================  ===========================

Log times: the problem and snapshot 0 at ``t0`` (the wall clock at open), snapshot ``k`` at
``t0 + k * LOG_STEP_NS`` (0.1 s: the snapshots are log-spaced in s already, so this plays the
flow's decades at an even, watchable pace), the plan messages one step after the last snapshot.
Header stamps are the wall clock when the snapshot was taken.

Snapshots reach the file (the operating system) in LZ4 chunks within 0.1 s of ``on_snapshot``
(``FLUSH_PERIOD`` after the last write, checked every half period): a process killed mid-plan
leaves a file whose snapshots up to then a streaming reader reads (it lacks only the summary
and footer).
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import re
import struct
import sys
import threading
import time
import uuid
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .problem import Problem
from .result import PlanResult, Snapshot

log = logging.getLogger(__name__)

try:  # the mcap extra; the node reports the ImportError as "not recorded"
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import CompressionType, Writer
    from mcap_ros2._dynamic import serialize_dynamic
except ImportError as _exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        f'recording needs the mcap and mcap-ros2-support packages ({_exc}); '
        'install aghf_planner[mcap]'
    ) from _exc

__all__ = [
    'FlowRecorder', 'RecordingError', 'recording_path', 'message_definition', 'qos_profile_yaml',
    'TOPICS', 'LOG_STEP_NS', 'PROFILE',
]

PROFILE = 'ros2'
LOG_STEP_NS = 100_000_000  # 0.1 s of log time per snapshot
NS = 1_000_000_000
SEPARATOR = '=' * 80
CHUNK_SIZE = 64 * 1024  # an upper bound: a flush ends the chunk sooner
FLUSH_PERIOD = 0.05  # seconds: held snapshots are written once the last write is this old
POLLER_IDLE = 5.0  # seconds without an open recorder before the poller thread stops
FORMAT_VERSION = 1

# Infinite durations as rmw (and so rosbag2) writes them: RMW_DURATION_INFINITE.
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}

#: topic -> (message type, durability, depth)
TOPICS: dict[str, tuple[str, str, int]] = {
    '/aghf/problem': ('std_msgs/msg/String', 'transient_local', 1),
    '/aghf/curve': ('nav_msgs/msg/Path', 'volatile', 10),
    '/aghf/snapshot': ('aghf_interfaces/msg/FlowSnapshot', 'volatile', 10),
    '/aghf/plan/path': ('nav_msgs/msg/Path', 'transient_local', 1),
    '/aghf/plan/controls': ('aghf_interfaces/msg/ControlTrajectory', 'transient_local', 1),
    '/aghf/plan/summary': ('std_msgs/msg/String', 'transient_local', 1),
}


class RecordingError(OSError):
    """Writing the recording failed; an OSError, so callers drop the recorder with a warning."""


def recording_path(directory: str | os.PathLike, system_name: str) -> Path:
    """``<directory>/<UTC timestamp>_<system>_<short uuid>.mcap`` (the folder is not created).

    The system name is reduced to letters, digits, ``-`` and ``_`` so it is safe in a file name.
    """
    stamp = datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    name = re.sub(r'[^A-Za-z0-9_-]+', '-', system_name).strip('-')[:64] or 'system'
    return Path(directory) / f'{stamp}_{name}_{uuid.uuid4().hex[:8]}.mcap'


@functools.lru_cache(maxsize=None)
def qos_profile_yaml(durability: str, depth: int) -> str:
    """The ``offered_qos_profiles`` channel metadata, as rosbag2 (Jazzy, format 9) writes it.

    A YAML list of one full profile: reliable, keep_last(``depth``), ``durability``, infinite
    deadline/lifespan/lease, automatic liveliness.
    """
    profile = {
        'history': 'keep_last',
        'depth': int(depth),
        'reliability': 'reliable',
        'durability': durability,
        'deadline': dict(_INFINITE),
        'lifespan': dict(_INFINITE),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(_INFINITE),
        'avoid_ros_namespace_conventions': False,
    }
    return yaml.safe_dump([profile], sort_keys=False, default_flow_style=False)


# --- message definitions (ros2msg schemas) -----------------------------------------------------

PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring',
})

# Used only when the .msg files are not installed (no ROS wheels): the definitions of the
# standard types the recording uses, without their comments.
VENDORED_MSGS: dict[str, str] = {
    'builtin_interfaces/Time': 'int32 sec\nuint32 nanosec\n',
    'builtin_interfaces/Duration': 'int32 sec\nuint32 nanosec\n',
    'std_msgs/Header': 'builtin_interfaces/Time stamp\nstring frame_id\n',
    'std_msgs/String': 'string data\n',
    'geometry_msgs/Point': 'float64 x\nfloat64 y\nfloat64 z\n',
    'geometry_msgs/Quaternion': 'float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n',
    'geometry_msgs/Pose': 'Point position\nQuaternion orientation\n',
    'geometry_msgs/PoseStamped': 'std_msgs/Header header\nPose pose\n',
    'nav_msgs/Path': 'std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n',
}
OWN_PACKAGE = 'aghf_interfaces'
SOURCE_MSG_DIR = Path(__file__).resolve().parent.parent / OWN_PACKAGE / 'msg'


def _share_dirs() -> list[Path]:
    """Install prefixes' share folders: AMENT_PREFIX_PATH first (overlays win), then the venv's."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    out: list[Path] = []
    for p in prefixes:
        share = Path(p) / 'share'
        if share not in out:
            out.append(share)
    return out


def _split_type(name: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``(pkg, Type)``."""
    parts = name.split('/')
    if len(parts) not in (2, 3) or (len(parts) == 3 and parts[1] != 'msg'):
        raise ValueError(f'not a message type name: {name!r}')
    return parts[0], parts[-1]


def msg_text(pkg: str, name: str) -> str:
    """The .msg text of ``pkg/name``: installed, else our source tree, else the vendored copy."""
    for share in _share_dirs():
        path = share / pkg / 'msg' / f'{name}.msg'
        if path.is_file():
            return path.read_text(encoding='utf-8')
    if pkg == OWN_PACKAGE and (SOURCE_MSG_DIR / f'{name}.msg').is_file():
        return (SOURCE_MSG_DIR / f'{name}.msg').read_text(encoding='utf-8')
    if f'{pkg}/{name}' in VENDORED_MSGS:
        return VENDORED_MSGS[f'{pkg}/{name}']
    raise FileNotFoundError(f'message definition {pkg}/msg/{name}.msg not found in '
                            f'{", ".join(str(s) for s in _share_dirs())}')


def _field_types(pkg: str, text: str) -> list[tuple[str, str]]:
    """The message types (not primitives) the fields of a .msg text refer to, in order."""
    found: list[tuple[str, str]] = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]
        if '=' in ftype:
            continue
        base = re.sub(r'\[.*\]$', '', ftype)
        base = re.sub(r'<=\d+$', '', base)
        if base in PRIMITIVES:
            continue
        dep = (base.split('/')[0], base.split('/')[-1]) if '/' in base else (pkg, base)
        if dep not in found:
            found.append(dep)
    return found


def message_definition(type_name: str) -> str:
    """The ros2msg schema of ``type_name`` (``pkg/msg/Type``): its .msg text, then each
    dependency's (depth first, once each) after a line of 80 ``=`` and ``MSG: pkg/Type``."""
    pkg, name = _split_type(type_name)
    root = msg_text(pkg, name)
    parts = [root.rstrip('\n') + '\n']
    seen = {(pkg, name)}
    stack = list(reversed(_field_types(pkg, root)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        text = msg_text(*dep)
        parts.append(f'{SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{text.rstrip(chr(10))}\n')
        stack.extend(reversed([d for d in _field_types(dep[0], text) if d not in seen]))
    return ''.join(parts)


# --- CDR encoding --------------------------------------------------------------------------------
# The messages written at every snapshot are encoded with numpy here: mcap_ros2's encoder walks
# each of the ~100 poses of a Path in Python (0.7 ms a message), which alone would slow a plan
# by more than the recording may. At open, each fast encoder is checked byte for byte against
# mcap_ros2's on a sample; should the schema have changed, the recorder uses mcap_ros2's.

_CDR_LE = b'\x00\x01\x00\x00'  # encapsulation: plain CDR, little endian


_TIME = struct.Struct('<iI')
_U32 = struct.Struct('<I')
_F64 = struct.Struct('<d')
_DD = struct.Struct('<dd')


class _Cdr:
    """A little-endian CDR writer (XCDR1, as ROS 2's rmw): offsets count after the header."""

    __slots__ = ('buf',)

    def __init__(self) -> None:
        self.buf = bytearray(_CDR_LE)

    def align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += bytes(pad)

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += _U32.pack(v)

    def time(self, ns: int) -> None:
        self.align(4)
        self.buf += _TIME.pack(*divmod(int(ns), NS))

    def string(self, s: str) -> None:
        raw = s.encode('utf-8') + b'\0'
        self.u32(len(raw))
        self.buf += raw

    def f64(self, v: float) -> None:
        self.align(8)
        self.buf += _F64.pack(v)

    def f64_array(self, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, dtype='<f8').ravel()
        self.u32(a.size)
        if a.size:
            self.align(8)
            self.buf += a.tobytes()

    def strings(self, items: Iterable[str]) -> None:
        items = list(items)
        self.u32(len(items))
        for s in items:
            self.string(s)

    def offset(self) -> int:
        return len(self.buf) - 4

    def bytes(self) -> bytes:
        return bytes(self.buf)


def _stamps(ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sec, nsec = np.divmod(ns, NS)
    return sec, nsec


def _offsets_ns(times: np.ndarray) -> np.ndarray:
    """Seconds (true time) to integer nanoseconds, non-finite values as 0."""
    t = np.asarray(times, dtype=float)
    if not np.isfinite(t).all():
        t = np.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0)
    return np.rint(np.clip(t, -1e9, 1e9) * NS).astype(np.int64)


def _pose_arrays(times: np.ndarray, states: np.ndarray, index: Mapping[str, int]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``(offsets ns (..., K), poses (..., K, 7))`` of states (..., K, n) by the pose map: x, y,
    z, then the quaternion (x, y, z, w) of the yaw; a state the map does not name is 0 (no yaw:
    the identity). Leading dimensions batch several curves."""
    states = np.asarray(states, dtype=float)
    poses = np.zeros((*states.shape[:-1], 7))
    for j, key in enumerate(('x', 'y', 'z')):
        if key in index:
            poses[..., j] = states[..., index[key]]
    if 'yaw' in index:
        half = 0.5 * states[..., index['yaw']]
        np.sin(half, out=poses[..., 5])
        np.cos(half, out=poses[..., 6])
    else:
        poses[..., 6] = 1.0
    return _offsets_ns(times), poses


@functools.lru_cache(maxsize=16)
def _pose_dtype(L: int) -> np.dtype:
    """A PoseStamped that starts 8-aligned, with a frame_id of ``L`` bytes (NUL included)."""
    head = 12 + L
    body = head + (-head % 8)
    return np.dtype({
        'names': ['sec', 'nsec', 'len', 'frame', 'pose'],
        'formats': ['<i4', '<u4', '<u4', ('u1', (L,)), ('<f8', (7,))],
        'offsets': [0, 4, 8, 12, body],
        'itemsize': body + 56,
    })


def encode_paths(stamps_ns: Sequence[int], frame_id: str, offsets_ns: np.ndarray,
                 poses: np.ndarray) -> list[bytes]:
    """nav_msgs/msg/Path messages, one per stamp: path ``h`` has poses ``poses[h]`` (K x 7:
    x, y, z, qx, qy, qz, qw), pose ``i`` stamped ``stamps_ns[h] + offsets_ns[h, i]``, all in
    ``frame_id``. One batch of numpy operations for all the paths."""
    H, K = poses.shape[:2]
    frame = frame_id.encode('utf-8') + b'\0'
    L = len(frame)
    # CDR offsets: header.stamp 0-8, header.frame_id from 8, len(poses) 4-aligned after it.
    after_frame = 8 + 4 + L
    head = _U32.pack(L) + frame + bytes(-after_frame % 4) + _U32.pack(K)
    if K == 0:
        return [_CDR_LE + _TIME.pack(*divmod(int(st), NS)) + head for st in stamps_ns]
    sec, nsec = _stamps(np.asarray(stamps_ns, dtype=np.int64)[:, None] + offsets_ns)
    # Pose 0 starts 4-aligned; its doubles are 8-aligned, so it ends, and every later pose
    # starts, 8-aligned (the records of _pose_dtype).
    pose0_doubles = after_frame + (-after_frame % 4) + 4 + 12 + L
    pad0 = bytes(-pose0_doubles % 8)
    frame_len = _U32.pack(L) + frame
    first = np.ascontiguousarray(poses[:, 0], dtype='<f8')
    if K > 1:
        rec = np.zeros((H, K - 1), _pose_dtype(L))
        rec['sec'], rec['nsec'], rec['len'] = sec[:, 1:], nsec[:, 1:], L
        rec['frame'] = np.frombuffer(frame, np.uint8)
        rec['pose'] = poses[:, 1:]
        rest = rec.tobytes()
        size = len(rest) // H
    else:
        rest, size = b'', 0
    out = []
    for h in range(H):
        out.append(b''.join((
            _CDR_LE, _TIME.pack(*divmod(int(stamps_ns[h]), NS)), head,
            _TIME.pack(int(sec[h, 0]), int(nsec[h, 0])), frame_len, pad0, first[h].tobytes(),
            rest[h * size:(h + 1) * size])))
    return out


def encode_path(stamp_ns: int, frame_id: str, offsets_ns: np.ndarray, poses: np.ndarray
                ) -> bytes:
    """A nav_msgs/msg/Path: pose ``i`` (x, y, z, qx, qy, qz, qw) stamped ``stamp_ns +
    offsets_ns[i]``, in ``frame_id``."""
    return encode_paths([stamp_ns], frame_id, np.asarray(offsets_ns)[None],
                        np.asarray(poses)[None])[0]


@functools.lru_cache(maxsize=64)
def _snapshot_parts(frame_id: str, state_names: tuple[str, ...]) -> tuple[bytes, bytes, bytes]:
    """The constant parts of a FlowSnapshot: header.frame_id (padded so that ``s`` is
    8-aligned), state_names (padded to 4) and the padding before the doubles of ``times``."""
    w = _Cdr()
    w.time(0)
    w.string(frame_id)
    w.align(8)
    frame_part = w.bytes()[12:]
    w.buf += bytes(16)  # s, action_value
    start = len(w.buf)
    w.strings(state_names)
    w.align(4)
    names_part = w.bytes()[start:]
    times_pad = bytes(-(w.offset() + 4) % 8)
    return frame_part, names_part, times_pad


def encode_flow_snapshot(stamp_ns: int, frame_id: str, s: float, action: float,
                         state_names: Iterable[str], times: np.ndarray, states: np.ndarray,
                         terminal_time: float) -> bytes:
    """An aghf_interfaces/msg/FlowSnapshot (states row-major)."""
    names = tuple(state_names)
    times = np.ascontiguousarray(times, dtype='<f8').ravel()
    states = np.ascontiguousarray(states, dtype='<f8').ravel()
    if not times.size or not states.size:
        w = _Cdr()
        w.time(stamp_ns)
        w.string(frame_id)
        w.f64(s)
        w.f64(action)
        w.strings(names)
        w.f64_array(times)
        w.f64_array(states)
        w.f64(terminal_time)
        return w.bytes()
    frame_part, names_part, times_pad = _snapshot_parts(frame_id, names)
    # After the doubles of times the offset is 8-aligned: the states' count, 4 bytes of
    # padding, their doubles, then terminal_time, all aligned.
    return b''.join((
        _CDR_LE, _TIME.pack(*divmod(int(stamp_ns), NS)), frame_part, _DD.pack(s, action),
        names_part, _U32.pack(times.size), times_pad, times.tobytes(),
        _U32.pack(states.size), b'\0\0\0\0', states.tobytes(), _F64.pack(terminal_time)))


def encode_control_trajectory(stamp_ns: int, frame_id: str, control_names: Iterable[str],
                              state_names: Iterable[str], terminal_time: float, energy: float,
                              time_s: np.ndarray, controls: np.ndarray, states: np.ndarray
                              ) -> bytes:
    """An aghf_interfaces/msg/ControlTrajectory: point ``k`` at ``time_s[k]`` from the start."""
    w = _Cdr()
    w.time(stamp_ns)
    w.string(frame_id)
    w.strings(control_names)
    w.strings(state_names)
    w.f64(terminal_time)
    w.f64(energy)
    K = len(time_s)
    w.u32(K)
    if K == 0:
        return w.bytes()
    controls = np.asarray(controls, dtype='<f8').reshape(K, -1)
    states = np.asarray(states, dtype='<f8').reshape(K, -1)
    m, n = controls.shape[1], states.shape[1]
    sec, nsec = _stamps(_offsets_ns(time_s))
    w.buf += _TIME.pack(int(sec[0]), int(nsec[0]))
    w.f64_array(controls[0])
    w.f64_array(states[0])
    if K > 1:
        # Later points start 8-aligned: duration 8, count 4 + pad 4, m doubles, count 4 + pad 4.
        def pad(count: int) -> int:
            return 8 if count else 4  # no doubles: no alignment after the count

        c_off = 8 + pad(m)
        s_count = c_off + 8 * m
        s_off = s_count + pad(n)
        size = s_off + 8 * n
        names = ['sec', 'nsec', 'cn', 'sn']
        formats: list[Any] = ['<i4', '<u4', '<u4', '<u4']
        offsets = [0, 4, 8, s_count]
        if m:
            names.append('c')
            formats.append(('<f8', (m,)))
            offsets.append(c_off)
        if n:
            names.append('s')
            formats.append(('<f8', (n,)))
            offsets.append(s_off)
        if size % 8:  # states empty: the points alternate between two layouts
            return _slow_control_trajectory(w, sec, nsec, controls, states)
        dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                          'itemsize': size})
        rec = np.zeros(K - 1, dtype)
        rec['sec'], rec['nsec'], rec['cn'], rec['sn'] = sec[1:], nsec[1:], m, n
        if m:
            rec['c'] = controls[1:]
        if n:
            rec['s'] = states[1:]
        w.buf += rec.tobytes()
    return w.bytes()


def _slow_control_trajectory(w: _Cdr, sec, nsec, controls, states) -> bytes:
    """Points 1.. one at a time (only for degenerate shapes: no controls or no states)."""
    for k in range(1, len(sec)):
        w.align(4)
        w.buf += _TIME.pack(int(sec[k]), int(nsec[k]))
        w.f64_array(controls[k])
        w.f64_array(states[k])
    return w.bytes()


def _time_dict(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), NS)
    return {'sec': sec, 'nanosec': nsec}


def _path_dict(stamp_ns, frame_id, offsets_ns, poses) -> dict[str, Any]:
    """The dict form of :func:`encode_path`'s message (for mcap_ros2's encoder)."""
    items = []
    for dt, p in zip(offsets_ns, poses, strict=True):
        items.append({
            'header': {'stamp': _time_dict(stamp_ns + int(dt)), 'frame_id': frame_id},
            'pose': {'position': dict(zip('xyz', map(float, p[:3]), strict=True)),
                     'orientation': dict(zip('xyzw', map(float, p[3:]), strict=True))},
        })
    return {'header': {'stamp': _time_dict(stamp_ns), 'frame_id': frame_id}, 'poses': items}


def _snapshot_dict(stamp_ns, frame_id, s, action, state_names, times, states, terminal_time):
    return {
        'header': {'stamp': _time_dict(stamp_ns), 'frame_id': frame_id},
        's': float(s), 'action_value': float(action), 'state_names': list(state_names),
        'times': [float(v) for v in np.ravel(times)],
        'states': [float(v) for v in np.ravel(states)],
        'terminal_time': float(terminal_time),
    }


def _trajectory_dict(stamp_ns, frame_id, control_names, state_names, terminal_time, energy,
                     time_s, controls, states):
    K = len(time_s)
    controls = np.asarray(controls, dtype=float).reshape(K, -1)
    states = np.asarray(states, dtype=float).reshape(K, -1)
    points = []
    for t, u, x in zip(time_s, controls, states, strict=True):
        ns = int(round(float(t) * NS))
        points.append({'time_from_start': _time_dict(ns), 'controls': [float(v) for v in u],
                       'states': [float(v) for v in x]})
    return {
        'header': {'stamp': _time_dict(stamp_ns), 'frame_id': frame_id},
        'control_names': list(control_names), 'state_names': list(state_names),
        'terminal_time': float(terminal_time), 'energy': float(energy), 'points': points,
    }


@functools.lru_cache(maxsize=None)
def _schema(msgtype: str) -> tuple[str, Callable[[Any], bytes]]:
    """The schema text of ``msgtype`` and mcap_ros2's encoder for it (read once a process)."""
    text = message_definition(msgtype)
    return text, serialize_dynamic(msgtype, text)[msgtype]


@functools.lru_cache(maxsize=64)
def _fast_encoders_ok(frame_id: str, state_names: tuple[str, ...],
                      control_names: tuple[str, ...], pose_items: tuple[tuple[str, int], ...]
                      ) -> dict[str, bool]:
    """Whether each numpy encoder gives mcap_ros2's bytes, on samples of this problem's shape.

    Three samples each, so that both the first element (4-aligned) and the rest (8-aligned)
    of the pose and point arrays are covered.
    """
    rng = np.random.default_rng(0)
    n, m = len(state_names), len(control_names)
    t = np.array([0.0, 0.25, 1.5])
    x = rng.normal(size=(3, n))
    u = rng.normal(size=(3, m))
    stamp = 1_700_000_000 * NS + 123_456_789
    off, poses = _pose_arrays(t, x, dict(pose_items))
    cases = {
        'path': ('nav_msgs/msg/Path', encode_path, _path_dict,
                 (stamp, frame_id, off, poses)),
        'snapshot': ('aghf_interfaces/msg/FlowSnapshot', encode_flow_snapshot, _snapshot_dict,
                     (stamp, frame_id, 0.5, 2.0, state_names, t, x, 1.5)),
        'trajectory': ('aghf_interfaces/msg/ControlTrajectory', encode_control_trajectory,
                       _trajectory_dict,
                       (stamp, frame_id, control_names, state_names, 1.5, 3.0, t, u, x)),
    }
    ok = {}
    try:  # a batch of paths gives each path's own bytes
        batch = encode_paths([stamp, stamp + 7], frame_id, np.stack([off, off + 3]),
                             np.stack([poses, poses[::-1]]))
        same = batch == [encode_path(stamp, frame_id, off, poses),
                         encode_path(stamp + 7, frame_id, off + 3, poses[::-1])]
    except Exception:
        same = False
    for kind, (msgtype, fast, build, args) in cases.items():
        try:
            ok[kind] = fast(*args) == _schema(msgtype)[1](build(*args)) and (
                same or kind != 'path')
        except Exception:  # a changed schema that the dict builder does not fit either
            ok[kind] = False
        if not ok[kind]:
            log.warning('recording: the numpy encoder of %s does not match the schema; '
                        'using mcap_ros2 (slower)', msgtype)
    return ok


_ENCODERS = {
    'path': (encode_path, _path_dict, 'nav_msgs/msg/Path'),
    'snapshot': (encode_flow_snapshot, _snapshot_dict, 'aghf_interfaces/msg/FlowSnapshot'),
    'trajectory': (encode_control_trajectory, _trajectory_dict,
                   'aghf_interfaces/msg/ControlTrajectory'),
}


# --- the recorder --------------------------------------------------------------------------------

def _num(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


class _Poller:
    """One daemon thread a process that writes the snapshots a recorder still holds once they
    are ``FLUSH_PERIOD`` old (a snapshot followed by a long pause in the flow). It runs while
    recorders are open and stops after ``POLLER_IDLE`` seconds without any."""

    lock = threading.Lock()
    recorders: weakref.WeakSet = weakref.WeakSet()
    thread: threading.Thread | None = None

    @classmethod
    def register(cls, recorder: FlowRecorder) -> None:
        with cls.lock:
            cls.recorders.add(recorder)
            if cls.thread is None:
                cls.thread = threading.Thread(target=cls._run, name='aghf-recording-flush',
                                              daemon=True)
                cls.thread.start()

    @classmethod
    def unregister(cls, recorder: FlowRecorder) -> None:
        with cls.lock:
            cls.recorders.discard(recorder)

    @classmethod
    def _run(cls) -> None:
        idle = 0.0
        while True:
            time.sleep(FLUSH_PERIOD / 2)
            with cls.lock:
                recorders = list(cls.recorders)
                if not recorders:
                    idle += FLUSH_PERIOD / 2
                    if idle >= POLLER_IDLE:
                        cls.thread = None
                        return
                    continue
            idle = 0.0
            for recorder in recorders:
                recorder._write_due()


class FlowRecorder:
    """Records one plan's s-evolution and result to an MCAP file (ros2 profile).

    ``on_snapshot`` is called in the solver thread at the flow's log-spaced values of s. It
    keeps the snapshot (the planner hands over arrays of its own) and returns at once unless
    the last write is ``FLUSH_PERIOD`` old; then it encodes what it holds with numpy, adds it to
    the MCAP chunk and flushes the chunk to the file. So a fast plan's burst of snapshots costs
    one write, a slow plan writes each snapshot as it comes, and a shared poller thread writes
    what is held ``FLUSH_PERIOD`` after the last write (checking every half period): a process
    killed mid-plan loses at most the last 0.1 s of snapshots. ``finish`` writes the rest and
    the plan, then closes; ``close`` is idempotent and ends the file (summary and footer) in
    every exit path; the recorder is also a context manager. Every failure to write is an
    ``OSError`` (:class:`RecordingError` for the rest), raised by the next call when the poller
    met it.
    """

    def __init__(self, path: str | os.PathLike, problem: Problem, *, frame_id: str = 'map',
                 request_text: str = '') -> None:
        self.path = Path(path)
        self.problem = problem
        self.frame_id = frame_id
        self.snapshots = 0  # snapshots received
        self._written = 0  # snapshots written to the file
        self._held: list[tuple[int, Snapshot]] = []  # (header stamp, snapshot) not yet written
        self._error: OSError | None = None
        self._lock = threading.Lock()
        self._closed = False
        self._finished = False
        self._state_names = tuple(problem.system.states)
        self._pose_index = {key: self._state_names.index(name)
                            for key, name in problem.system.pose_map().items()
                            if name in self._state_names}
        self._t0 = time.time_ns()
        self._file = open(self.path, 'wb')  # noqa: SIM115 - closed by close()
        try:
            self._writer = Writer(self._file, chunk_size=CHUNK_SIZE,
                                  compression=CompressionType.LZ4)
            self._writer.start(profile=PROFILE, library=f'aghf_planner {_version()}')
            self._channels: dict[str, int] = {}
            self._sequence: dict[str, int] = {}
            schemas: dict[str, int] = {}
            for topic, (msgtype, durability, depth) in TOPICS.items():
                if msgtype not in schemas:
                    schemas[msgtype] = self._writer.register_schema(
                        msgtype, SchemaEncoding.ROS2, _schema(msgtype)[0].encode('utf-8'))
                self._channels[topic] = self._writer.register_channel(
                    topic, MessageEncoding.CDR, schemas[msgtype],
                    {'offered_qos_profiles': qos_profile_yaml(durability, depth)})
                self._sequence[topic] = 0
            self._fast = _fast_encoders_ok(frame_id, self._state_names,
                                           tuple(problem.system.controls),
                                           tuple(sorted(self._pose_index.items())))
            self._write('/aghf/problem', self._t0,
                        self._string(self._problem_text(request_text)))
            self._flush()
        except BaseException as exc:
            self._closed = True
            self._file.close()
            self.path.unlink(missing_ok=True)
            if isinstance(exc, OSError) or not isinstance(exc, Exception):
                raise
            raise RecordingError(f'{self.path}: cannot start the recording: {exc}') from exc
        _Poller.register(self)

    # --- the interface ---------------------------------------------------------------------------
    def on_snapshot(self, snapshot: Snapshot) -> None:
        """Record the curve (Path) and the FlowSnapshot at log time t0 + k * 0.1 s."""
        with self._lock:
            if self._closed or self._finished:
                return
            self._raise_error()
            self._held.append((time.time_ns(), snapshot))
            self.snapshots += 1
            if time.monotonic() - self._last_flush >= FLUSH_PERIOD:
                self._write_held()

    def finish(self, result: PlanResult) -> None:
        """Write the plan (path, controls, summary) after the last snapshot, then close."""
        with self._lock:
            if self._closed or self._finished:
                return
            self._finished = True
            self._raise_error()
            self._write_held(flush=False)
            try:
                log_time = self._t0 + self._written * LOG_STEP_NS
                stamp = time.time_ns()
                if result.time.size:
                    off, poses = _pose_arrays(result.time, np.asarray(result.states),
                                              self._pose_index)
                    self._write('/aghf/plan/path', log_time,
                                self._encode('path', stamp, self.frame_id, off, poses))
                    self._write('/aghf/plan/controls', log_time, self._encode(
                        'trajectory', stamp, self.frame_id, result.control_names,
                        result.state_names, result.terminal_time, result.energy, result.time,
                        result.controls, result.states))
                self._write('/aghf/plan/summary', log_time,
                            self._string(json.dumps(self._summary(result))))
            except OSError:
                raise
            except Exception as exc:
                raise RecordingError(f'{self.path}: recording the plan failed: {exc}') from exc
        self.close()

    def close(self) -> None:
        """Write what is held, end the file (summary, footer) and close it; idempotent."""
        _Poller.unregister(self)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if self._error is None:
                    self._write_held(flush=False)
                self._writer.finish()
            except Exception as exc:
                if isinstance(exc, OSError):
                    raise
                raise RecordingError(f'{self.path}: ending the recording failed: {exc}'
                                     ) from exc
            finally:
                self._file.close()

    def __enter__(self) -> FlowRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write_due(self) -> None:
        """The poller's call: write the held snapshots once they are FLUSH_PERIOD old."""
        if not self._lock.acquire(blocking=False):
            return  # the solver thread is writing; it will come again
        try:
            if (self._held and not self._closed and self._error is None
                    and time.monotonic() - self._last_flush >= FLUSH_PERIOD):
                self._write_held()
        except OSError as exc:
            self._error = exc
        finally:
            self._lock.release()

    # --- helpers (called with the lock held) -----------------------------------------------------
    def _write(self, topic: str, log_time: int, data: bytes) -> None:
        seq = self._sequence[topic] = self._sequence[topic] + 1
        self._writer.add_message(self._channels[topic], log_time=log_time, data=data,
                                 publish_time=log_time, sequence=seq)

    def _flush(self) -> None:
        """End the open chunk and push the file's buffer to the operating system."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def _write_held(self, flush: bool = True) -> None:
        """Encode and write the held snapshots (then flush the chunk): the curves of each run
        of equally shaped snapshots in one batch of numpy operations."""
        held = self._held
        try:
            i = 0
            while i < len(held):
                shape = np.shape(held[i][1].states)
                j = i + 1
                while j < len(held) and np.shape(held[j][1].states) == shape:
                    j += 1
                group = held[i:j]
                stamps = [stamp for stamp, _ in group]
                states = np.stack([np.asarray(sn.states, dtype=float) for _, sn in group])
                times = np.stack([np.asarray(sn.time, dtype=float) for _, sn in group])
                off, poses = _pose_arrays(times, states, self._pose_index)
                if self._fast['path']:
                    paths = encode_paths(stamps, self.frame_id, off, poses)
                else:
                    paths = [self._encode('path', st, self.frame_id, off[h], poses[h])
                             for h, st in enumerate(stamps)]
                for h, (stamp, sn) in enumerate(group):
                    log_time = self._t0 + self._written * LOG_STEP_NS
                    self._write('/aghf/curve', log_time, paths[h])
                    self._write('/aghf/snapshot', log_time, self._encode(
                        'snapshot', stamp, self.frame_id, sn.s, sn.action, self._state_names,
                        times[h], states[h], sn.terminal_time))
                    self._written += 1
                i = j
            held.clear()
            if flush:
                self._flush()
        except OSError as exc:
            held.clear()
            self._error = exc
            raise
        except Exception as exc:
            held.clear()
            self._error = RecordingError(f'{self.path}: recording a snapshot failed: {exc}')
            raise self._error from exc

    def _raise_error(self) -> None:
        if self._error is not None:
            raise self._error

    def _encode(self, kind: str, *args: Any) -> bytes:
        fast, build, msgtype = _ENCODERS[kind]
        if self._fast[kind]:
            return fast(*args)
        return _schema(msgtype)[1](build(*args))

    @staticmethod
    def _string(text: str) -> bytes:
        return _schema('std_msgs/msg/String')[1]({'data': text})

    def _problem_text(self, request_text: str) -> str:
        return json.dumps({
            'format': FORMAT_VERSION,
            'recorder': f'aghf_planner {_version()}',
            'frame_id': self.frame_id,
            'log_step_seconds': LOG_STEP_NS / NS,
            'pose_map': self.problem.system.pose_map(),
            'problem': _plain(self.problem.describe()),
            'request': request_text,
        })

    @staticmethod
    def _summary(result: PlanResult) -> dict[str, Any]:
        return {
            'success': bool(result.success),
            'status': int(result.status),
            'status_name': result.status.name,
            'message': result.message,
            'T': _num(result.terminal_time),
            'E': _num(result.energy),
            'endpoint_error': _num(result.endpoint_error),
            'solve_seconds': _num(result.solve_seconds),
        }


def _plain(value: Any) -> Any:
    """JSON-able copy: tuples to lists, numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _num(float(value))
    return value if value is None or isinstance(value, str) else str(value)


def _version() -> str:
    from . import __version__

    return __version__
