"""FlowRecorder: one plan's heat flow and result into an MCAP file (ros2 profile).

The caller's thread only queues what it is handed (``on_snapshot`` returns at once). One writer
thread per recorder sleeps until something is queued, gives the rest of a burst ``FLUSH_PERIOD``
to come, then encodes it all, adds it to the open LZ4 chunk and flushes the chunk to the file:
a snapshot is on disk within 0.1 s, and a process killed mid-plan leaves a readable file.
``close`` stops the thread, then writes the rest and ends the file in the caller's thread.
"""

from __future__ import annotations

import functools
import itertools
import json
import os
import queue
import re
import threading
import time
import uuid
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from ..poses import pose_arrays, pose_index
from ..result import NS, PlanResult, Snapshot, finite_or_none
from . import encode
from .schemas import message_definition

if TYPE_CHECKING:  # the problem module pulls in sympy; the recorder needs only its attributes
    from ..problem import Problem

PROFILE = 'ros2'
LOG_STEP_NS = 100_000_000  # 0.1 s of log time per snapshot
CHUNK_SIZE = 64 * 1024  # an upper bound: a flush ends the chunk sooner
FLUSH_PERIOD = 0.05  # seconds a burst of snapshots is gathered before it is written and flushed
FORMAT_VERSION = 2
"""2: the summary's keys are PlanResult.summary()'s (terminal_time, energy; 1 had T, E)."""

#: topic -> (message type, durability, depth)
TOPICS: dict[str, tuple[str, str, int]] = {
    '/aghf/problem': ('std_msgs/msg/String', 'transient_local', 1),
    '/aghf/curve': ('nav_msgs/msg/Path', 'volatile', 10),
    '/aghf/snapshot': ('aghf_interfaces/msg/FlowSnapshot', 'volatile', 10),
    '/aghf/plan/path': ('nav_msgs/msg/Path', 'transient_local', 1),
    '/aghf/plan/controls': ('aghf_interfaces/msg/ControlTrajectory', 'transient_local', 1),
    '/aghf/plan/summary': ('std_msgs/msg/String', 'transient_local', 1),
}

# Infinite durations as rmw (and so rosbag2) writes them: RMW_DURATION_INFINITE.
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}


class RecordingError(OSError):
    """Writing the recording failed; an OSError, so callers drop the recorder with a warning."""


def recording_path(directory: str | os.PathLike, system_name: str) -> Path:
    """``<directory>/<UTC timestamp>_<system>_<short uuid>.mcap`` (the folder is not created);
    the system name reduced to letters, digits, ``-`` and ``_``."""
    stamp = datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    name = re.sub(r'[^A-Za-z0-9_-]+', '-', system_name).strip('-')[:64] or 'system'
    return Path(directory) / f'{stamp}_{name}_{uuid.uuid4().hex[:8]}.mcap'


@functools.lru_cache(maxsize=None)
def qos_profile_yaml(durability: str, depth: int) -> str:
    """The ``offered_qos_profiles`` channel metadata as rosbag2 (Jazzy, format 9) writes it:
    one full profile, reliable, keep_last(``depth``), infinite durations, automatic liveliness."""
    return yaml.safe_dump([{
        'history': 'keep_last', 'depth': int(depth), 'reliability': 'reliable',
        'durability': durability, 'deadline': dict(_INFINITE), 'lifespan': dict(_INFINITE),
        'liveliness': 'automatic', 'liveliness_lease_duration': dict(_INFINITE),
        'avoid_ros_namespace_conventions': False,
    }], sort_keys=False, default_flow_style=False)


class FlowRecorder:
    """Records one plan's s-evolution and result to an MCAP file (ros2 profile).

    ``on_snapshot`` (the solver's thread, at the flow's log-spaced s) queues the snapshot with
    its wall-clock stamp; the planner hands over arrays of its own, so nothing is copied. Log
    times: the problem and snapshot 0 at ``t0`` (the wall clock at open), snapshot ``k`` at
    ``t0 + k * LOG_STEP_NS``, the plan one step after the last snapshot. ``finish`` queues the
    plan and closes; ``close`` (idempotent, also on leaving a ``with`` block) writes what is
    queued and ends the file. A write that fails is an ``OSError`` (:class:`RecordingError` for
    the rest), raised once, by the next call; the thread then drops what comes.
    """

    def __init__(self, path: str | os.PathLike, problem: Problem, *, frame_id: str = 'map',
                 request_text: str = '') -> None:
        self.path = Path(path)
        self.problem = problem
        self.frame_id = frame_id
        self.snapshots = 0  # snapshots received
        self._state_names = tuple(problem.system.states)
        self._pose_index = pose_index(problem.system.pose_map(), self._state_names)
        self._t0 = time.time_ns()
        self._queue: queue.Queue[tuple[str, int, Any] | None] = queue.Queue()
        self._stop = threading.Event()
        self._left: list[Any] = []  # what the writer thread held when it stopped
        self._error: OSError | None = None
        self._error_raised = False
        self._closed = False
        self._file = open(self.path, 'wb')  # noqa: SIM115 - closed by close()
        try:
            self._start(request_text)
        except BaseException as exc:
            self._file.close()
            self.path.unlink(missing_ok=True)
            if isinstance(exc, OSError) or not isinstance(exc, Exception):
                raise
            raise RecordingError(f'{self.path}: cannot start the recording: {exc}') from exc
        self._thread = threading.Thread(target=self._run, name='aghf-recording', daemon=True)
        self._thread.start()

    # --- the interface (the caller's thread) -----------------------------------------------------
    def on_snapshot(self, snapshot: Snapshot) -> None:
        """Queue the curve (Path) and the FlowSnapshot; ignored once finished or closed."""
        if self._closed:
            return
        self._raise_error()
        self._queue.put(('snapshot', time.time_ns(), snapshot))
        self.snapshots += 1

    def finish(self, result: PlanResult) -> None:
        """Write the plan (path, controls, summary) after the last snapshot, then close."""
        if self._closed:
            return
        self._raise_error()
        self._queue.put(('plan', time.time_ns(), result))
        self.close()

    def close(self) -> None:
        """Write what is queued, end the file (summary, footer) and close it; idempotent.

        The writer thread stops first (at once, unless it is writing a burst); the rest is
        written here, in the caller's thread, which would have to wait for it anyway.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._queue.put(None)
        self._thread.join()
        try:
            self._write([item for item in self._take(self._left) if item is not None])
            self._guarded(self._writer.finish, after_error=True)
        finally:
            self._file.close()
        self._raise_error()

    def __enter__(self) -> FlowRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _raise_error(self) -> None:
        if self._error is not None and not self._error_raised:
            self._error_raised = True
            raise self._error

    # --- the file --------------------------------------------------------------------------------
    def _start(self, request_text: str) -> None:
        """Header, schemas and channels, the problem message, flushed to the file."""
        from .. import __version__

        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.LZ4)
        self._writer.start(profile=PROFILE, library=f'aghf_planner {__version__}')
        schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = dict.fromkeys(TOPICS, 0)
        for topic, (msgtype, durability, depth) in TOPICS.items():
            if msgtype not in schemas:
                schemas[msgtype] = self._writer.register_schema(
                    msgtype, SchemaEncoding.ROS2, message_definition(msgtype).encode('utf-8'))
            self._channels[topic] = self._writer.register_channel(
                topic, MessageEncoding.CDR, schemas[msgtype],
                {'offered_qos_profiles': qos_profile_yaml(durability, depth)})
        self._written = 0  # snapshots written
        self._add('/aghf/problem', self._t0, encode.encode_string(json.dumps({
            'format': FORMAT_VERSION, 'recorder': f'aghf_planner {__version__}',
            'frame_id': self.frame_id, 'log_step_seconds': LOG_STEP_NS / NS,
            'pose_map': self.problem.system.pose_map(),
            'problem': _plain(self.problem.describe()), 'request': request_text})))
        self._writer.flush()

    def _add(self, topic: str, log_time: int, data: bytes) -> None:
        self._sequence[topic] += 1
        self._writer.add_message(self._channels[topic], log_time=log_time, data=data,
                                 publish_time=log_time, sequence=self._sequence[topic])

    def _run(self) -> None:
        """The writer thread: asleep until something is queued, then ``FLUSH_PERIOD`` for the
        rest of a burst to come, then all of it written and flushed; at close it returns,
        leaving what it holds to :meth:`close`."""
        while True:
            items = [self._queue.get()]
            if items[0] is None or self._stop.wait(FLUSH_PERIOD):
                break
            if self._take(items)[-1] is None:  # close's mark (last: nothing comes after it)
                break
            self._write(items)
        self._left = items

    def _take(self, items: list[Any]) -> list[Any]:
        """``items``, then everything queued now."""
        while not self._queue.empty():
            items.append(self._queue.get())
        return items

    def _write(self, items: list[tuple[str, int, Any]]) -> None:
        """Encode and add the items (none after a failure), then flush the chunk."""
        # Runs of equally shaped snapshots are encoded as one batch; finish's plan comes last.
        for kind, run in itertools.groupby(items, key=lambda item: (
                item[0], np.shape(item[2].states) if item[0] == 'snapshot' else None)):
            self._guarded(self._add_snapshots if kind[0] == 'snapshot' else self._add_plan,
                          list(run))
        if items:
            self._guarded(self._writer.flush)

    def _guarded(self, action, *args: Any, after_error: bool = False) -> None:
        """Run a write (after a failed one only if ``after_error``); keep the first failure."""
        if self._error is not None and not after_error:
            return
        try:
            action(*args)
        except OSError as exc:
            self._error = self._error or exc
        except Exception as exc:  # an encoder or mcap failure: still the recording's fault
            self._error = self._error or RecordingError(f'{self.path}: recording failed: {exc}')

    def _add_snapshots(self, run: list[tuple[str, int, Snapshot]]) -> None:
        """Each snapshot's curve (Path) and FlowSnapshot, at t0 + k * LOG_STEP_NS."""
        stamps = [stamp for _, stamp, _ in run]
        paths = encode.encode_paths(stamps, self.frame_id, *pose_arrays(
            np.stack([snap.time for _, _, snap in run]),
            np.stack([snap.states for _, _, snap in run]), self._pose_index))
        for path, (_, stamp, snap) in zip(paths, run, strict=True):
            log_time = self._t0 + self._written * LOG_STEP_NS
            self._add('/aghf/curve', log_time, path)
            self._add('/aghf/snapshot', log_time, encode.encode_flow_snapshot(
                stamp, self.frame_id, snap, self._state_names))
            self._written += 1

    def _add_plan(self, run: list[tuple[str, int, PlanResult]]) -> None:
        """The plan (path, controls, summary), one log step after the last snapshot."""
        log_time = self._t0 + self._written * LOG_STEP_NS
        for _, stamp, result in run:
            if result.time.size:
                self._add('/aghf/plan/path', log_time, encode.encode_path(
                    stamp, self.frame_id, *pose_arrays(result.time, result.states,
                                                              self._pose_index)))
                self._add('/aghf/plan/controls', log_time,
                          encode.encode_control_trajectory(stamp, self.frame_id, result))
            self._add('/aghf/plan/summary', log_time,
                      encode.encode_string(json.dumps(result.summary())))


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
        return finite_or_none(float(value))
    return value if value is None or isinstance(value, str) else str(value)
