"""CDR bytes of the recorded messages: rosbags' serialiser, and numpy for nav_msgs/Path.

A curve's Path holds one PoseStamped per grid point (~100), which rosbags' serialiser walks in
Python (0.24 ms a message); :func:`encode_path` writes the same bytes with numpy in 0.01 ms.
test_recording checks it byte for byte against rosbags. Everything else goes through rosbags.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..poses import offsets_ns
from ..result import NS, PlanResult, Snapshot
from .schemas import typestore

CDR_LE = b'\x00\x01\x00\x00'  # encapsulation: plain CDR, little endian

_TIME = struct.Struct('<iI')
_U32 = struct.Struct('<I')


@functools.lru_cache(maxsize=16)
def _pose_dtype(size: int) -> np.dtype:
    """A PoseStamped that starts 8-aligned, with a frame_id of ``size`` bytes (NUL included)."""
    body = 12 + size + (-(12 + size) % 8)
    return np.dtype({'names': ['sec', 'nsec', 'len', 'frame', 'pose'],
                     'formats': ['<i4', '<u4', '<u4', ('u1', (size,)), ('<f8', (7,))],
                     'offsets': [0, 4, 8, 12, body], 'itemsize': body + 56})


def encode_paths(stamps_ns: Sequence[int], frame_id: str, offsets: np.ndarray,
                 poses: np.ndarray) -> list[bytes]:
    """nav_msgs/msg/Path messages, one per stamp: path ``h`` has the poses ``poses[h]`` (K x 7:
    x, y, z, qx, qy, qz, qw), pose ``i`` stamped ``stamps_ns[h] + offsets[h, i]``, all in
    ``frame_id``; one batch of numpy operations for all the paths.

    CDR offsets count after the encapsulation header. The first PoseStamped starts 4-aligned
    (after the count); its doubles are 8-aligned, so every later one starts 8-aligned: those
    are one record array.
    """
    H, K = poses.shape[:2]
    frame = frame_id.encode('utf-8') + b'\0'
    frame_part = _U32.pack(len(frame)) + frame
    count = bytes(-(8 + len(frame_part)) % 4) + _U32.pack(K)
    heads = [_TIME.pack(*divmod(int(st), NS)) + frame_part + count for st in stamps_ns]
    if K == 0:
        return [CDR_LE + head for head in heads]
    sec, nsec = np.divmod(np.asarray(stamps_ns, dtype=np.int64)[:, None] + offsets, NS)
    pad = bytes(-(len(heads[0]) + 8 + len(frame_part)) % 8)
    rest = np.zeros((H, K - 1), _pose_dtype(len(frame)))
    rest['sec'], rest['nsec'], rest['len'] = sec[:, 1:], nsec[:, 1:], len(frame)
    rest['frame'] = np.frombuffer(frame, np.uint8)
    rest['pose'] = poses[:, 1:]
    first = np.ascontiguousarray(poses[:, 0], dtype='<f8')
    return [b''.join((CDR_LE, heads[h], _TIME.pack(int(sec[h, 0]), int(nsec[h, 0])), frame_part,
                      pad, first[h].tobytes(), rest[h].tobytes())) for h in range(H)]


def encode_path(stamp_ns: int, frame_id: str, offsets: np.ndarray, poses: np.ndarray) -> bytes:
    """One nav_msgs/msg/Path (see :func:`encode_paths`)."""
    return encode_paths([stamp_ns], frame_id, np.asarray(offsets)[None],
                        np.asarray(poses)[None])[0]


# --- through rosbags -----------------------------------------------------------------------------

def _types() -> Any:
    return typestore().types


def _serialize(msg: Any) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def _time(ns: int, name: str = 'builtin_interfaces/msg/Time') -> Any:
    sec, nsec = divmod(int(ns), NS)
    return _types()[name](sec=sec, nanosec=nsec)


def _header(stamp_ns: int, frame_id: str) -> Any:
    return _types()['std_msgs/msg/Header'](stamp=_time(stamp_ns), frame_id=frame_id)


def _doubles(values: Any) -> np.ndarray:
    return np.ascontiguousarray(values, dtype='<f8').ravel()


def encode_string(text: str) -> bytes:
    """A std_msgs/msg/String."""
    return _serialize(_types()['std_msgs/msg/String'](data=text))


def encode_flow_snapshot(stamp_ns: int, frame_id: str, snapshot: Snapshot,
                         state_names: Sequence[str]) -> bytes:
    """An aghf_interfaces/msg/FlowSnapshot of ``snapshot`` (states row-major)."""
    return _serialize(_types()['aghf_interfaces/msg/FlowSnapshot'](
        header=_header(stamp_ns, frame_id), s=float(snapshot.s),
        action_value=float(snapshot.action), state_names=list(state_names),
        times=_doubles(snapshot.time), states=_doubles(snapshot.states),
        terminal_time=float(snapshot.terminal_time), stage=int(snapshot.stage),
        penalty=float(snapshot.penalty), endpoint_error=float(snapshot.endpoint_error)))


def encode_control_trajectory(stamp_ns: int, frame_id: str, result: PlanResult) -> bytes:
    """An aghf_interfaces/msg/ControlTrajectory of the plan: point ``k`` at ``result.time[k]``."""
    types = _types()
    point = types['aghf_interfaces/msg/ControlTrajectoryPoint']
    K = len(result.time)
    controls = _doubles(result.controls).reshape(K, -1)  # rows: contiguous float64 already
    states = _doubles(result.states).reshape(K, -1)
    points = [point(time_from_start=_time(ns, 'builtin_interfaces/msg/Duration'),
                    controls=u, states=x)
              for ns, u, x in zip(offsets_ns(result.time), controls, states, strict=True)]
    return _serialize(types['aghf_interfaces/msg/ControlTrajectory'](
        header=_header(stamp_ns, frame_id), control_names=list(result.control_names),
        state_names=list(result.state_names), terminal_time=float(result.terminal_time),
        energy=float(result.energy), points=points))
