"""The ROS 2 planning node 'aghf_planner': the PlanMotion service and action over the core.

- service ``~/plan`` (aghf_interfaces/srv/PlanMotion) and action ``~/plan_motion``
  (aghf_interfaces/action/PlanMotion, with feedback s, action value and elapsed time);
- on every successful plan, ``~/path`` (nav_msgs/Path) and ``~/control_trajectory``
  (aghf_interfaces/msg/ControlTrajectory), reliable and transient local, depth 1.

The solve runs off the executor's threads: one worker thread takes the requests in turn and hands
each to the solver process (:mod:`aghf_planner.solver_process`), so the node keeps answering while
it plans, and a plan that overruns its time limit or ignores a cancel (in a step the core cannot
interrupt) is killed with its process instead of keeping the node busy. A request that finds the
planner busy is answered BUSY at once (``busy_policy: reject``) or waits in a bounded queue
(``queue``). Requests become problems, and results answers, only through :mod:`msg_adapters`.

Run: ``aghf-planner-node`` or ``python -m aghf_planner.node [--ros-args -p name:=value ...]``.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import rclpy
import yaml
from nav_msgs.msg import OccupancyGrid
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.msg import ControlTrajectory
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner.errors import ProblemError
from aghf_planner.problem import Limits
from aghf_planner.result import PlanResult, PlanStatus, Snapshot
from aghf_planner.solver_process import SolverProcess
from msg_adapters import (
    ErrorCode,
    PlanJob,
    RequestDefaults,
    RequestLimits,
    error_name,
    feedback_from_snapshot,
    fill_answer,
    fill_error,
    job_from_request,
    one_line,
)

NODE_NAME = 'aghf_planner'
BUSY_POLICIES = ('reject', 'queue')
# Executor threads beyond the ones a full queue can keep waiting: for cancels, BUSY answers,
# goal requests and parameter services.
SPARE_THREADS = 4
# The signals that stop the node (each answers everything in flight first).
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})
# Seconds between two checks of the stop flag while spinning.
SPIN_PERIOD = 0.05
# Seconds a waiting request looks again at its goal's cancel flag (cancelled while queued).
QUEUE_POLL = 0.05
# Seconds the node spins on at shutdown for the answers to go out (they are CANCELLED at once).
DRAIN_TIMEOUT = 0.3
# Depth of the request queues of the service and the action's goal, cancel and result services:
# a burst of this many requests at once is held until answered (BUSY included), not dropped
# as with the default depth of 10.
REQUEST_DEPTH = 1000
# Characters of a request's own text (its system name) that go into one log line.
LOG_ECHO = 120

LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
REQUESTS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=REQUEST_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def echo(text: str, limit: int = LOG_ECHO) -> str:
    """``text`` for a log line: cut *before* it is formatted (a request field can be megabytes)."""
    return one_line(str(text)[:limit + 1], limit)


def _float_range(low: float, high: float) -> dict[str, Any]:
    return {'floating_point_range': [FloatingPointRange(from_value=low, to_value=high, step=0.0)]}


def _int_range(low: int, high: int) -> dict[str, Any]:
    return {'integer_range': [IntegerRange(from_value=low, to_value=high, step=1)]}


_REQUEST = RequestDefaults()  # the core's solver defaults
_WIRE = RequestLimits()
# name, default, description, descriptor extras. The README has the same table.
PARAMETERS = (
    ('default_penalty', _REQUEST.penalty,
     'Penalty of the AGHF metric on the uncontrolled directions, for requests with penalty 0',
     _float_range(1e-3, 1e12)),
    ('default_grid_points', _REQUEST.grid_points,
     'Grid points of the path, for requests with grid_points 0', _int_range(3, 100_000)),
    ('default_s_max', _REQUEST.s_max,
     'Flow time s at which the heat flow stops, for requests with s_max 0',
     _float_range(1e-6, 1e6)),
    ('default_tolerance', _REQUEST.tolerance,
     'Largest endpoint miss of the integrated path for NONE, for requests with tolerance 0',
     _float_range(1e-12, 1e6)),
    ('planning_timeout', _REQUEST.timeout,
     'Wall-clock limit of one plan in seconds, for requests with timeout 0',
     _float_range(0.001, 86_400.0)),
    ('frame_id', _REQUEST.frame_id,
     'Frame of the returned path, for requests with an empty frame_id', {}),
    ('max_grid_points', 2000,
     'Largest grid_points a request may ask for (more is INVALID_REQUEST)',
     _int_range(3, 100_000)),
    ('max_state_dimension', 16,
     'Largest number of states a system may have (more is INVALID_REQUEST)', _int_range(1, 64)),
    ('max_s_max', 1e6, 'Largest s_max a request may ask for (more is INVALID_REQUEST)',
     _float_range(1e-6, 1e6)),
    ('max_timeout', 86_400.0,
     'Largest timeout a request may ask for, in seconds (more is INVALID_REQUEST)',
     _float_range(0.001, 86_400.0)),
    ('max_definition_length', _WIRE.max_definition_length,
     'Largest system_definition a request may carry, in characters (more is INVALID_REQUEST)',
     _int_range(100, 10_000_000)),
    ('busy_policy', 'reject',
     "While a plan runs: 'reject' answers new requests BUSY at once, 'queue' lets up to "
     'queue_size of them wait their turn (BUSY when the queue is full)', {}),
    ('queue_size', 4, "Requests that may wait under busy_policy 'queue' (read only)",
     {**_int_range(1, 64), 'read_only': True}),
    ('record_by_default', False,
     'Record every plan to an MCAP file, not only the requests with record set', {}),
    ('recording_dir', '.', 'Folder of the recordings; it must exist and be writable', {}),
    ('feedback_period', 0.1, 'Least seconds between two action feedback messages',
     _float_range(0.0, 60.0)),
    ('map_topic', '',
     'nav_msgs/OccupancyGrid topic (transient local, as a Nav2 map server) whose latest map '
     'serves requests without a map of their own; empty = none (read only)',
     {'read_only': True}),
    ('result_timeout', 60,
     'Seconds an action result stays available after its goal ended (read only); each kept '
     'result holds its plan in memory', {**_int_range(1, 86_400), 'read_only': True}),
)


@dataclass(frozen=True)
class Settings:
    """The node's parameters as read for one request."""

    defaults: RequestDefaults
    limits: Limits
    wire: RequestLimits
    busy_policy: str
    queue_size: int
    record_by_default: bool
    recording_dir: str
    feedback_period: float

    @property
    def capacity(self) -> int:
        """Requests admitted at once: the one planning, plus the queue."""
        return 1 + (self.queue_size if self.busy_policy == 'queue' else 0)


class Admission:
    """Counts the requests admitted (planning or queued) against the capacity."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._admitted = 0

    def try_admit(self, capacity: int) -> bool:
        with self._lock:
            if self._admitted >= capacity:
                return False
            self._admitted += 1
            return True

    def release(self) -> None:
        with self._lock:
            self._admitted -= 1


class InFlight:
    """Counts the requests and goals not answered yet, so that shutdown can wait for them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._count = 0

    def enter(self) -> None:
        with self._lock:
            self._count += 1

    def leave(self) -> None:
        with self._lock:
            self._count -= 1

    @property
    def count(self) -> int:
        with self._lock:
            return self._count


class Stopping(Exception):
    """The node shuts down while the request waits: it is answered CANCELLED."""


@dataclass
class Outcome:
    """What the worker thread hands back: the result, the recording and any warnings."""

    result: PlanResult
    recording: str
    warnings: list[str]


class PlannerNode(Node):
    """The 'aghf_planner' node: the PlanMotion service and action, and the plan topics."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.add_on_set_parameters_callback(self._check_parameters)
        for name, default, description, extras in PARAMETERS:
            self.declare_parameter(
                name, default, ParameterDescriptor(description=description, **extras)
            )
        self._stopping = threading.Event()
        self._stopped = Future()  # done at shutdown: every waiting request wakes at once
        self._admission = Admission()
        self._in_flight = InFlight()
        self._solver = ThreadPoolExecutor(max_workers=1, thread_name_prefix='aghf_solver')
        self._solver.submit(lambda: None)  # its thread now, not at the first plan: see main()
        self._process = SolverProcess(log=self.get_logger().info)
        self._path_pub = self.create_publisher(PathMsg, '~/path', LATCHED)
        self._trajectory_pub = self.create_publisher(
            ControlTrajectory, '~/control_trajectory', LATCHED
        )
        group = ReentrantCallbackGroup()
        self._service = self.create_service(
            PlanMotionService, '~/plan', self._on_plan, callback_group=group, qos_profile=REQUESTS
        )
        self._action = ActionServer(
            self, PlanMotionAction, '~/plan_motion',
            execute_callback=self._on_execute,
            goal_callback=self._on_goal,
            cancel_callback=self._on_cancel,
            callback_group=group,
            goal_service_qos_profile=REQUESTS,
            result_service_qos_profile=REQUESTS,
            cancel_service_qos_profile=REQUESTS,
            # rclpy keeps a finished goal's result 900 s by default: at a goal a second, 900
            # plans in memory (+33 kB per 30-point plan measured; a 2000-point one holds more).
            result_timeout=self.get_parameter('result_timeout').value,
        )
        self._latest_map = None  # issue 13: the map_topic's latest grid
        map_topic = self.get_parameter('map_topic').value
        if map_topic:
            self._map_sub = self.create_subscription(
                OccupancyGrid, map_topic, self._on_map, LATCHED, callback_group=group)
        self.get_logger().info(
            f'ready: service {self._service.service_name}, action '
            f'{self.resolve_topic_name("~/plan_motion")}'
        )

    @property
    def executor_threads(self) -> int:
        """Threads a MultiThreadedExecutor needs so that a full queue blocks nobody."""
        return self.get_parameter('queue_size').value + 1 + SPARE_THREADS

    # --- parameters ----------------------------------------------------------------------------
    def _check_parameters(self, parameters) -> SetParametersResult:
        for p in parameters:
            if p.name == 'busy_policy' and p.value not in BUSY_POLICIES:
                return SetParametersResult(
                    successful=False,
                    reason=f'busy_policy: {p.value!r} is not one of {", ".join(BUSY_POLICIES)}',
                )
        return SetParametersResult(successful=True)

    def _settings(self) -> Settings:
        p = {name: self.get_parameter(name).value for name, *_ in PARAMETERS}
        return Settings(
            defaults=RequestDefaults(
                penalty=p['default_penalty'],
                grid_points=p['default_grid_points'],
                s_max=p['default_s_max'],
                tolerance=p['default_tolerance'],
                timeout=p['planning_timeout'],
                frame_id=p['frame_id'],
            ),
            limits=Limits(
                max_grid_points=p['max_grid_points'], max_dimension=p['max_state_dimension'],
                max_s_max=p['max_s_max'],
            ),
            wire=RequestLimits(max_definition_length=p['max_definition_length'],
                               max_timeout=p['max_timeout']),
            busy_policy=p['busy_policy'],
            queue_size=p['queue_size'],
            record_by_default=p['record_by_default'],
            recording_dir=p['recording_dir'],
            feedback_period=p['feedback_period'],
        )

    # --- the map topic (issue 13) ---------------------------------------------------------------
    def _on_map(self, msg: OccupancyGrid) -> None:
        self._latest_map = msg

    def _job(self, request, settings: Settings) -> PlanJob:
        """The request's job; with the latest map_topic map when it carries none and its
        system has a pose x, y (a system without one plans as if there were no map)."""
        job = job_from_request(request, settings.defaults, settings.limits, settings.wire)
        if (self._latest_map is None or request.map.info.width
                or not {'x', 'y'} <= set(job.problem.system.pose_map())):
            return job
        request.map = self._latest_map
        return job_from_request(request, settings.defaults, settings.limits, settings.wire)

    # --- service and action callbacks ------------------------------------------------------------
    def _on_plan(self, request, response):
        self._in_flight.enter()
        try:
            return self._serve(request, response, admitted=False)
        finally:
            self._in_flight.leave()

    def _on_goal(self, goal_request) -> GoalResponse:
        # The goal takes its place here; _serve releases it. It is in flight until _on_execute
        # has answered it.
        if self._stopping.is_set() or not self._admission.try_admit(self._settings().capacity):
            self.get_logger().warning(
                f'goal for {echo(goal_request.system or "a defined system")!r} rejected: '
                + ('the node is shutting down' if self._stopping.is_set() else 'busy'))
            return GoalResponse.REJECT
        self._in_flight.enter()
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        return CancelResponse.ACCEPT

    def _on_execute(self, goal_handle):
        try:
            result = self._serve(goal_handle.request, PlanMotionAction.Result(), admitted=True,
                                 goal_handle=goal_handle)
            if result.error_code == ErrorCode.NONE:
                goal_handle.succeed()
            elif result.error_code == ErrorCode.CANCELLED:
                _cancel_goal(goal_handle)
            else:
                goal_handle.abort()
            return result
        finally:
            self._in_flight.leave()

    # --- one request, service or action ----------------------------------------------------------
    def _serve(self, request, answer, *, admitted: bool, goal_handle=None):
        """Validate, plan in the worker thread and fill ``answer``; never raises.

        ``admitted``: the request already holds its place (an accepted goal); it is released
        here either way.
        """
        t0 = time.monotonic()
        kind = 'goal' if goal_handle is not None else 'request'
        held = admitted
        try:
            settings = self._settings()
            job = self._job(request, settings)
            if not held:
                held = not self._stopping.is_set() and self._admission.try_admit(
                    settings.capacity)
                if not held:
                    return fill_error(answer, ErrorCode.BUSY, self._busy_message(settings))
            self.get_logger().info(
                f'{kind} {job.problem.system.name} admitted: {job.problem.solver.grid_points} '
                f'grid points, timeout {job.timeout:g} s')
            future = self._solver.submit(self._solve, job, settings, goal_handle, t0)
            outcome = self._await(future, goal_handle)
            return self._answer(answer, job, outcome, kind)
        except Stopping:  # planning or queued when the node shut down
            return fill_error(answer, ErrorCode.CANCELLED,
                              'cancelled: the planner node is shutting down',
                              planning_time=time.monotonic() - t0)
        except CancelledError:  # a goal cancelled while it waited its turn: it never started
            return fill_error(answer, ErrorCode.CANCELLED, 'cancelled before planning began',
                              planning_time=time.monotonic() - t0)
        except ProblemError as exc:
            self.get_logger().warning(f'{kind} rejected: {exc}')
            return fill_error(answer, exc, planning_time=time.monotonic() - t0)
        except Exception as exc:  # the last resort: log the trace, answer, stay up
            self.get_logger().error(f'{kind} failed unexpectedly:\n{traceback.format_exc()}')
            return fill_error(answer, ErrorCode.SOLVER_FAILED, f'internal error: {exc}',
                              planning_time=time.monotonic() - t0)
        finally:
            if held:
                self._admission.release()

    def _await(self, future: Future, goal_handle) -> Outcome:
        """The outcome of ``future``; Stopping once the node shuts down, CancelledError when the
        goal is cancelled before its plan started (it is taken off the queue)."""
        while True:
            wait((future, self._stopped), timeout=QUEUE_POLL, return_when=FIRST_COMPLETED)
            # Stop first: the running plan's process is killed then, and its outcome says so.
            if self._stopped.done():
                future.cancel()
                raise Stopping
            if future.done():
                return future.result()
            if goal_handle is not None and goal_handle.is_cancel_requested and future.cancel():
                raise CancelledError

    def _busy_message(self, settings: Settings) -> str:
        if self._stopping.is_set():
            return 'busy: the planner node is shutting down'
        return (f'busy: a plan is running (busy_policy {settings.busy_policy}, at most '
                f'{settings.capacity} admitted); try again later')

    def _answer(self, answer, job: PlanJob, outcome: Outcome, kind: str):
        """Fill ``answer`` from the plan, log it, and publish the plan when it succeeded."""
        fill_answer(
            answer, outcome.result,
            pose_map=job.problem.system.pose_map(),
            frame_id=job.frame_id,
            stamp=self.get_clock().now().to_msg(),
            warnings=outcome.warnings,
            recording=outcome.recording,
        )
        result = outcome.result
        self.get_logger().info(
            f'{kind} {job.problem.system.name}: {error_name(answer.error_code)} '
            f'(T = {result.terminal_time:.4g}, E = {result.energy:.4g}, '
            f'endpoint error = {result.endpoint_error:.3g}, {result.solve_seconds:.3f} s)'
            + (f': {answer.error_msg}' if answer.error_msg else '')
        )
        if answer.error_code == ErrorCode.NONE:
            self._path_pub.publish(answer.path)
            self._trajectory_pub.publish(answer.controls)
        return answer

    # --- the worker thread -----------------------------------------------------------------------
    def _solve(self, job: PlanJob, settings: Settings, goal_handle, t0: float) -> Outcome:
        """Plan ``job`` (in the solver thread), feeding the action and the recorder.

        Action feedback: the first and the last snapshot always, those in between at most one
        per ``feedback_period``, so that a client's progress ends at the final s.
        """
        def should_stop() -> bool:
            return self._stopping.is_set() or (
                goal_handle is not None and goal_handle.is_cancel_requested
            )

        if should_stop():  # cancelled (or shut down) just as its turn came: never started
            return Outcome(PlanResult(success=False, status=PlanStatus.CANCELLED,
                                      message='cancelled before planning began'), '', [])
        warnings: list[str] = []
        recorder, recording = None, ''
        if job.record or settings.record_by_default:
            recorder, recording = self._open_recorder(job, settings, warnings)
        last_feedback = -float('inf')
        unsent: Snapshot | None = None

        def publish(snapshot: Snapshot, now: float) -> None:
            goal_handle.publish_feedback(
                feedback_from_snapshot(snapshot, now - t0, PlanMotionAction.Feedback))

        def on_snapshot(snapshot: Snapshot) -> None:
            nonlocal recorder, recording, last_feedback, unsent
            if recorder is not None:
                try:
                    recorder.on_snapshot(snapshot)
                except OSError as exc:
                    recorder, recording = self._drop_recorder(recorder, exc, warnings)
            if goal_handle is None:
                return
            now = time.monotonic()
            if now - last_feedback >= settings.feedback_period:
                last_feedback, unsent = now, None
                publish(snapshot, now)
            else:
                unsent = snapshot

        wants_snapshots = recorder is not None or goal_handle is not None
        result = self._process.plan(job.problem, timeout=job.timeout, should_stop=should_stop,
                                    on_snapshot=on_snapshot if wants_snapshots else None)
        if unsent is not None and not self._stopping.is_set():
            publish(unsent, time.monotonic())  # the last snapshot, at the final s
        if recorder is not None:
            try:
                recorder.finish(result)
            except OSError as exc:
                recorder, recording = self._drop_recorder(recorder, exc, warnings)
            finally:
                if recorder is not None:
                    recorder.close()
        return Outcome(result, recording, warnings)

    def _open_recorder(self, job: PlanJob, settings: Settings, warnings: list[str]):
        """A FlowRecorder for ``job``, or None with a warning; never fails the plan."""
        try:
            from aghf_planner.recording import FlowRecorder, recording_path
        except ImportError as exc:
            warnings.append(f'not recorded: the recorder is not available ({exc})')
            self.get_logger().warning(warnings[-1])
            return None, ''
        try:
            # Absolute: a client in another folder (or on another machine's mount) reads it.
            path = recording_path(Path(settings.recording_dir).expanduser().absolute(),
                                  job.problem.system.name)
            recorder = FlowRecorder(
                path, job.problem, frame_id=job.frame_id,
                request_text=yaml.safe_dump(job.mapping, sort_keys=False),
            )
        except OSError as exc:
            warnings.append(f'not recorded: recording_dir {settings.recording_dir!r}: {exc}')
            self.get_logger().warning(warnings[-1])
            return None, ''
        return recorder, str(path)

    def _drop_recorder(self, recorder, exc: OSError, warnings: list[str]):
        warnings.append(f'recording stopped: {exc}')
        self.get_logger().warning(warnings[-1])
        try:
            recorder.close()
        except OSError:
            pass
        return None, ''

    # --- shutdown ------------------------------------------------------------------------------
    def stop(self) -> None:
        """Refuse new requests, wake every waiting one (they answer CANCELLED at once, the
        running plan and the queued alike), drop the queue and kill the solver process (a plan
        has nothing worth a grace); idempotent and quick."""
        self._stopping.set()
        if not self._stopped.done():
            self._stopped.set_result(None)
        self._solver.shutdown(wait=False, cancel_futures=True)
        self._process.close(grace=0.0)

    def drain(self, executor, timeout: float = DRAIN_TIMEOUT) -> bool:
        """After :meth:`stop`: spin ``executor`` until every request and goal in flight has its
        answer sent (at most ``timeout`` s); True if all have.

        An answer goes out after its callback returns, in the task that ran it (a goal's result
        in its execution task): the tasks must have finished too, or destroying the node would
        cut the sending off ('Failed to send result response').
        """
        deadline = time.monotonic() + timeout
        while self._in_flight.count > 0 or _tasks_pending(executor):
            if time.monotonic() > deadline:
                return False
            executor.spin_once(timeout_sec=0.01)
        return True

    def destroy_node(self) -> None:
        self.stop()
        self._action.destroy()
        super().destroy_node()


def _tasks_pending(executor) -> bool:
    """True while a task of ``executor`` (a callback, a goal's execution) has not finished.

    Reads the executor's task list (private in rclpy Jazzy); with an rclpy without it, False.
    """
    tasks, lock = getattr(executor, '_tasks', None), getattr(executor, '_tasks_lock', None)
    if tasks is None or lock is None:
        return False
    with lock:
        return any(not task.done() for task, *_ in tasks)


def _cancel_goal(goal_handle) -> None:
    """End a goal CANCELED, also one that no client asked to cancel (the node shuts down).

    rclpy's goal handle only takes CANCELED from CANCELING, which only a client's cancel request
    reaches; the same CANCEL_GOAL event rclpy sends then is sent here first (its private
    ``_update_state``). With an rclpy that lacks it, the goal is aborted (its result still says
    CANCELLED).
    """
    if not goal_handle.is_cancel_requested:
        try:
            goal_handle._update_state(_rclpy.GoalEvent.CANCEL_GOAL)
        except (AttributeError, RuntimeError):
            goal_handle.abort()
            return
    goal_handle.canceled()


def start_all_threads(executor: MultiThreadedExecutor, count: int) -> None:
    """Start the executor's ``count`` worker threads now.

    rclpy's pool starts a thread whenever none is idle, up to ``count``, and never ends one, so
    the node's thread count would creep up with the concurrency it has seen. Started up front, the
    count is constant from the start: growth is a leak. (Uses the pool's private attribute; with
    another rclpy, nothing is done.)
    """
    pool = getattr(executor, '_executor', None)
    if not isinstance(pool, ThreadPoolExecutor):
        return
    barrier = threading.Barrier(count)  # each task waits for all: no thread is idle until then
    for future in [pool.submit(barrier.wait, 10.0) for _ in range(count)]:
        try:
            future.result(timeout=15.0)
        except (threading.BrokenBarrierError, TimeoutError):
            pass


def main(args: list[str] | None = None) -> NoReturn:
    """Entry point of ``aghf-planner-node``: run the node, then exit the process.

    The process ends with ``os._exit`` once the node is shut down, every request answered and
    stdout/stderr flushed: the interpreter's own finalisation would spend another half second
    unloading sympy and scipy, which a supervisor waiting for the node to stop should not wait for.
    """
    code = run(args)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run(args: list[str] | None = None) -> int:
    """Spin the node on a MultiThreadedExecutor until SIGINT or SIGTERM; the exit code.

    SIGINT and SIGTERM set a stop flag that the spin loop checks every ``SPIN_PERIOD``: rclpy's
    own signal handler (Jazzy 7.1) now and then fails to wake a spinning executor, which left
    the node running after SIGINT. At the stop every request and goal in flight is answered
    CANCELLED (:meth:`PlannerNode.stop`, :meth:`PlannerNode.drain`) before the node goes.
    """
    stop = threading.Event()
    for signum in STOP_SIGNALS:
        signal.signal(signum, lambda *_: stop.set())
    # Every thread started from here on (DDS's, the executor's, the solver's) inherits a mask
    # that blocks the stop signals, so they reach the main thread only: delivered to a DDS
    # thread, a signal interrupts its system call, and now and then the answers sent at the
    # stop were lost ('Failed to send result response').
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    node = executor = None
    code = 0
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = PlannerNode()
        executor = MultiThreadedExecutor(num_threads=node.executor_threads)
        start_all_threads(executor, node.executor_threads)
        executor.add_node(node)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterException as exc:  # e.g. -p busy_policy:=often, or out of range
        print(f'{NODE_NAME}: {exc}', file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            node.stop()
            if executor is not None:
                node.drain(executor)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
