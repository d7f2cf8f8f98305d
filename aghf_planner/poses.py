"""A plan's states as poses: positions, yaw quaternions and nanosecond time offsets in bulk.

One home for the arithmetic that the ROS answers (msg_adapters) and the recordings share.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .result import NS


def pose_index(pose_map: Mapping[str, str], state_names: Sequence[str]) -> dict[str, int]:
    """The state index of each pose key (x, y, z, yaw) that ``pose_map`` names among the states."""
    names = list(state_names)
    return {key: names.index(name) for key, name in pose_map.items() if name in names}


def offsets_ns(times: np.ndarray) -> np.ndarray:
    """Seconds (true time) to integer nanoseconds, non-finite values as 0, within 1e9 s."""
    t = np.asarray(times, dtype=float)
    if not np.abs(t).max(initial=0.0) <= 1e9:  # NaN, infinite or huge: the rare path
        t = np.clip(np.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0), -1e9, 1e9)
    return np.rint(t * NS).astype(np.int64)


def pose_arrays(times: np.ndarray, states: np.ndarray, index: Mapping[str, int]
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(offsets ns (..., K), poses (..., K, 7))`` of states (..., K, n) by the pose index: x,
    y, z, then the quaternion (x, y, z, w) of the yaw; a state the index does not name is 0 (no
    yaw: the identity). Leading dimensions batch several curves."""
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
    return offsets_ns(times), poses
