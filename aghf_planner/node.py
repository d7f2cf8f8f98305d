"""The ROS 2 planning node 'aghf_planner': the PlanMotion service and action over the core.

- service ``~/plan`` (aghf_interfaces/srv/PlanMotion) and action ``~/plan_motion``
  (aghf_interfaces/action/PlanMotion, with feedback s, action value and elapsed time);
- on every successful plan, ``~/path`` (nav_msgs/Path) and ``~/control_trajectory``
  (aghf_interfaces/msg/ControlTrajectory), reliable and transient local, depth 1.

As ros2/examples' queueing action server and Nav2's planner server: the callbacks are
coroutines on one SingleThreadedExecutor that never block it. An admitted request goes into a
bounded ``collections.deque`` and its callback awaits the future that the one worker thread
completes; the worker hands each request to the solver process
(:mod:`aghf_planner.solver_process`; a request that finds the worker idle is sent there by its
callback already, so that the plan starts before the worker thread gets the GIL), so a plan
that overruns its time limit or ignores a cancel (in a step the core cannot interrupt) is
killed with its process instead of keeping the node busy. A request that finds the planner
busy is answered BUSY at once (``busy_policy: reject``) or waits in the queue (``queue``).
Requests become problems, and results answers, only through
:mod:`msg_adapters`.

Run: ``aghf-planner-node`` or ``python -m aghf_planner.node [--ros-args -p name:=value ...]``.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import rclpy
import yaml
from action_msgs.srv import CancelGoal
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
from rclpy.executors import (
    ExternalShutdownException,
    ShutdownException,
    SingleThreadedExecutor,
    TimeoutException,
)
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.msg import ControlTrajectory
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner.errors import ProblemError
from aghf_planner.limits import Limits
from aghf_planner.result import PlanResult, PlanStatus, Snapshot
from aghf_planner.solver_process import START_TIMEOUT, Sent, SolverProcess
from aghf_planner.systems import MAX_DIMENSION
from msg_adapters import (
    ErrorCode,
    PlanJob,
    RequestDefaults,
    error_name,
    feedback_from_snapshot,
    fill_answer,
    fill_error,
    job_from_request,
    one_line,
)

NODE_NAME = 'aghf_planner'
BUSY_POLICIES = ('reject', 'queue')
# The signals that stop the node (each answers everything in flight first).
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})
# Seconds between two checks of the stop flag while spinning.
SPIN_PERIOD = 0.05
# Seconds the node spins on at shutdown for the answers to go out (they are CANCELLED at once).
DRAIN_TIMEOUT = 0.3
# Depth of the request queues of the service and the action's goal, cancel and result services:
# a burst of this many requests at once is held until answered (BUSY included), not dropped
# as with the default depth of 10.
REQUEST_DEPTH = 1000
# Characters of a request's own text (its system name) that go into one log line.
LOG_ECHO = 120
SHUTTING_DOWN = 'cancelled: the planner node is shutting down'
NOT_STARTED = 'cancelled before planning began'


class _Stopped(Exception):
    """Raised in a callback whose request was still being checked when the node stopped."""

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
_LIMITS = Limits()  # the core's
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
     _float_range(0.001, _LIMITS.max_timeout)),
    ('frame_id', _REQUEST.frame_id,
     'Frame of the returned path, for requests with an empty frame_id', {}),
    ('max_grid_points', 2000,
     'Largest grid_points a request may ask for (more is INVALID_REQUEST)',
     _int_range(3, 100_000)),
    ('max_state_dimension', 16,
     'Largest number of states a system may have (more is INVALID_REQUEST)',
     _int_range(1, MAX_DIMENSION)),
    ('max_s_max', 1e6, 'Largest s_max a request may ask for (more is INVALID_REQUEST)',
     _float_range(1e-6, 1e6)),
    ('max_timeout', _LIMITS.max_timeout,
     'Largest timeout a request may ask for, in seconds (more is INVALID_REQUEST)',
     _float_range(0.001, _LIMITS.max_timeout)),
    ('max_definition_length', _LIMITS.max_definition_length,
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


_AS_NAMED = ('busy_policy', 'queue_size', 'record_by_default', 'recording_dir', 'feedback_period')
"""The parameters that are the Settings fields of the same name."""


@dataclass(frozen=True)
class Settings:
    """The node's parameters as read for one request."""

    defaults: RequestDefaults
    limits: Limits
    busy_policy: str
    queue_size: int
    record_by_default: bool
    recording_dir: str
    feedback_period: float

    @property
    def capacity(self) -> int:
        """Requests admitted at once: the one planning, plus the queue."""
        return 1 + (self.queue_size if self.busy_policy == 'queue' else 0)


@dataclass(eq=False)
class Job:
    """An admitted request: what to plan, for which goal (None: a service call), and the future
    that the worker (or a cancel, or shutdown) completes with its answer."""

    plan: PlanJob
    settings: Settings
    answer_type: type
    goal: Any
    t0: float
    done: Future = field(default_factory=Future)
    summary: str = ''  # the log line of its outcome, once planned
    summarised: Any = None  # the answer that line describes (the worker's)
    sent: Sent | None = None  # sent to the solver process at admission (it found it idle)

    @property
    def kind(self) -> str:
        """How log lines name it."""
        return 'goal' if self.goal is not None else 'request'

    @property
    def wants_snapshots(self) -> bool:
        """Whether the solver process streams the flow's snapshots: a goal's feedback, a
        recording."""
        return self.goal is not None or self.plan.record or self.settings.record_by_default


class PlannerNode(Node):
    """The 'aghf_planner' node: the PlanMotion service and action, and the plan topics."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.add_on_set_parameters_callback(self._check_parameters)
        for name, default, description, extras in PARAMETERS:
            self.declare_parameter(
                name, default, ParameterDescriptor(description=description, **extras)
            )
        # The queue, the running job, the admitted count and the stop flag, under one lock.
        self._lock = threading.Condition()
        self._queue: deque[Job] = deque()
        self._running: Job | None = None
        self._admitted = 0  # queued, running, and goals accepted but not yet queued
        self._accepted: dict[int, Any] = {}  # those goals (by id), each holding its place
        self._stopping = False
        self._cancelling: Future | None = None  # the node's own cancel of its goals, at shutdown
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
            handle_accepted_callback=self._on_accepted,
            cancel_callback=self._on_cancel,
            callback_group=group,
            goal_service_qos_profile=REQUESTS,
            result_service_qos_profile=REQUESTS,
            cancel_service_qos_profile=REQUESTS,
            # rclpy keeps a finished goal's result 900 s by default: at a goal a second, 900
            # plans in memory (+33 kB per 30-point plan measured; a 2000-point one holds more).
            result_timeout=self.get_parameter('result_timeout').value,
        )
        # At shutdown the node cancels its own goals as a client would (all goals: an empty
        # CancelGoal request), so that they end CANCELED: rclpy's goal handle reaches CANCELED
        # only from CANCELING, which only its cancel service enters.
        self._cancel_client = self.create_client(
            CancelGoal, self.resolve_topic_name('~/plan_motion') + '/_action/cancel_goal',
            callback_group=group)
        self._latest_map = None  # issue 13: the map_topic's latest grid
        map_topic = self.get_parameter('map_topic').value
        if map_topic:
            self._map_sub = self.create_subscription(
                OccupancyGrid, map_topic, self._on_map, LATCHED, callback_group=group)
        self._worker = threading.Thread(target=self._work, name='aghf_worker', daemon=True)
        self._worker.start()
        # A request that defines its system is checked on a thread of its own: parsing the
        # definition can take seconds (3.4 s for 90 kB within the default limits), and the
        # executor's thread must stay free for cancels, BUSY answers and the stop.
        self._checker = ThreadPoolExecutor(max_workers=1, thread_name_prefix='aghf_check')
        self._checker.submit(int).result()  # its thread starts now: the thread count is constant
        self._checks: set[Future] = set()  # the checks in progress, which a stop ends
        self.get_logger().info(
            f'ready: service {self._service.service_name}, action '
            f'{self.resolve_topic_name("~/plan_motion")}'
        )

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
                max_s_max=p['max_s_max'], max_definition_length=p['max_definition_length'],
                max_timeout=p['max_timeout'],
            ),
            **{name: p[name] for name in _AS_NAMED},
        )

    # --- the map topic (issue 13) ---------------------------------------------------------------
    def _on_map(self, msg: OccupancyGrid) -> None:
        self._latest_map = msg

    def _job(self, request, settings: Settings) -> PlanJob:
        """The request's job; with the latest map_topic map when it carries none and its
        system has a pose x, y (a system without one plans as if there were no map)."""
        job = job_from_request(request, settings.defaults, settings.limits)
        if (self._latest_map is None or request.map.info.width
                or not {'x', 'y'} <= set(job.problem.system.pose_map())):
            return job
        request.map = self._latest_map
        return job_from_request(request, settings.defaults, settings.limits)

    # --- service and action callbacks (coroutines: they await, never block) ---------------------
    async def _on_plan(self, request, response):
        return await self._serve(request, type(response), None)

    def _on_goal(self, goal_request) -> GoalResponse:
        # A look; an accepted goal takes its place in _on_accepted, in the same step of the
        # executor (no other callback runs in between), so a call that comes before its
        # execute callback finds the node busy, not the goal. A goal whose response rclpy fails
        # to send never gets there, and holds no place.
        if not self._has_room(self._settings().capacity):
            self.get_logger().warning(
                f'goal for {echo(goal_request.system or "a defined system")!r} rejected: '
                + ('the node is shutting down' if self._stopping else 'busy'))
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_accepted(self, goal_handle) -> None:
        """Right after _on_goal accepted it: the goal takes its place, then executes."""
        if self._admit(self._settings().capacity):
            with self._lock:
                self._accepted[id(goal_handle)] = goal_handle
        try:
            goal_handle.execute()
        except BaseException:  # it will not execute: the place is free again
            with self._lock:
                self._release(self._accepted.pop(id(goal_handle), None) is not None)
            raise

    def _on_cancel(self, goal_handle) -> CancelResponse:
        """Accept; a goal still in the queue leaves it at once, answered CANCELLED (rclpy then
        moves it to CANCELING, and _on_execute ends it CANCELED)."""
        with self._lock:
            job = next((j for j in self._queue if j.goal is goal_handle and j.sent is None),
                       None)  # a job sent already is planning: the solver sees the cancel
            if job is not None:
                self._queue.remove(job)
        if job is not None:
            self._finish(job, self._error(job, ErrorCode.CANCELLED, NOT_STARTED))
        return CancelResponse.ACCEPT

    async def _on_execute(self, goal_handle):
        answer = await self._serve(goal_handle.request, PlanMotionAction.Result, goal_handle)
        if answer.error_code == ErrorCode.NONE:
            goal_handle.succeed()
        elif answer.error_code != ErrorCode.CANCELLED:
            goal_handle.abort()
        else:
            if not goal_handle.is_cancel_requested and self._cancelling is not None:
                await self._cancelling  # shutdown: the node's own cancel of every goal
            if goal_handle.is_cancel_requested:
                goal_handle.canceled()
            else:  # the cancel service was not reachable: the result still says CANCELLED
                goal_handle.abort()
        return answer

    async def _serve(self, request, answer_type: type, goal_handle):
        """Validate, queue and await the answer of one request or goal; never raises.

        A call takes its place here (or is BUSY), once it is valid; a goal took its place
        when it was accepted (:meth:`_on_accepted`), and gives it back if it is not queued.
        """
        t0 = time.monotonic()
        kind = 'goal' if goal_handle is not None else 'request'
        with self._lock:  # a goal's place, taken when it was accepted
            placed = self._accepted.pop(id(goal_handle), None) is not None
        try:
            settings = self._settings()

            def check() -> Job:
                return Job(self._job(request, settings), settings, answer_type, goal_handle, t0)
            job = await self._off_thread(check) if request.system_definition else check()
        except _Stopped:
            self._release(placed)
            return fill_error(answer_type(), ErrorCode.CANCELLED, SHUTTING_DOWN,
                              planning_time=time.monotonic() - t0)
        except ProblemError as exc:
            self.get_logger().warning(f'{kind} rejected: {exc}')
            self._release(placed)
            return fill_error(answer_type(), exc, planning_time=time.monotonic() - t0)
        except Exception as exc:  # the last resort: log the trace, answer, stay up
            self.get_logger().error(f'{kind} failed unexpectedly:\n{traceback.format_exc()}')
            self._release(placed)
            return fill_error(answer_type(), ErrorCode.SOLVER_FAILED, f'internal error: {exc}',
                              planning_time=time.monotonic() - t0)
        with self._lock:
            if goal_handle is not None and self._stopping:  # accepted just before the stop
                self._release(placed)
                return self._error(job, ErrorCode.CANCELLED, SHUTTING_DOWN)
            if not placed and not self._admit(settings.capacity):
                return fill_error(answer_type(), ErrorCode.BUSY, self._busy_message(settings))
            if self._running is None and not self._queue and not (
                    goal_handle is not None and goal_handle.is_cancel_requested):
                # the worker is idle: the solver starts now, not once the worker has the GIL
                # (after this callback and the executor's next wait set: 0.5-1 ms measured)
                job.sent = self._process.send_if_ready(
                    job.plan.problem, timeout=job.plan.timeout, snapshots=job.wants_snapshots)
            self._queue.append(job)
            self._lock.notify()
        self.get_logger().info(
            f'{kind} {job.plan.problem.system.name} admitted: '
            f'{job.plan.problem.solver.grid_points} grid points, timeout {job.plan.timeout:g} s')
        answer = await job.done
        self.executor.create_task(self._announce, job, answer)  # runs once the answer is out
        return answer

    async def _off_thread(self, fn: Callable[[], Any]) -> Any:
        """``fn()`` on the checker thread, awaited: the executor's thread goes on meanwhile."""
        done = Future()
        with self._lock:
            if self._stopping:
                raise _Stopped()
            self._checks.add(done)

        def run() -> None:
            try:
                value, error = fn(), None
            except Exception as exc:  # handed to the awaiting callback, which answers it
                value, error = None, exc
            with self._lock:
                self._checks.discard(done)
                if done.done():  # the node stopped meanwhile
                    return
                if error is None:
                    done.set_result(value)
                else:
                    done.set_exception(error)
            executor = self.executor
            if executor is not None:
                executor.wake()

        self._checker.submit(run)
        return await done

    def _announce(self, job: Job, answer) -> None:
        """After the answer was sent, on the executor's thread (it would share the GIL with
        the worker otherwise): the outcome's log line, and a successful plan on the topics."""
        if job.summary and job.summarised is answer:
            self.get_logger().info(job.summary)
        elif answer.error_code != ErrorCode.NONE:  # answered otherwise (a stop, a cancel)
            self.get_logger().info(
                f'{job.kind} {job.plan.problem.system.name}: '
                f'{error_name(answer.error_code)}: {answer.error_msg}')
        if answer.error_code == ErrorCode.NONE:
            self._path_pub.publish(answer.path)
            self._trajectory_pub.publish(answer.controls)

    # --- admission -------------------------------------------------------------------------------
    def _has_room(self, capacity: int) -> bool:
        with self._lock:
            return not self._stopping and self._admitted < capacity

    def _admit(self, capacity: int) -> bool:
        """Take a place (the lock may be held already: it is reentrant)."""
        with self._lock:
            if not self._has_room(capacity):
                return False
            self._admitted += 1
            return True

    def _release(self, placed: bool) -> None:
        """Free a place taken but never given to a job (a goal answered before queueing)."""
        if placed:
            with self._lock:
                self._admitted -= 1

    def _finish(self, job: Job, answer) -> bool:
        """Complete ``job`` with ``answer`` and free its place, unless it has its answer
        already (the first wins: the worker, a cancel in the queue, or shutdown)."""
        with self._lock:
            if job.done.done():
                return False
            job.done.set_result(answer)
            self._admitted -= 1
        executor = self.executor
        if executor is not None:
            executor.wake()  # the awaiting callback runs on
        return True

    def _error(self, job: Job, code: ErrorCode, message: str):
        return fill_error(job.answer_type(), code, message,
                          planning_time=time.monotonic() - job.t0)

    def _busy_message(self, settings: Settings) -> str:
        if self._stopping:
            return 'busy: the planner node is shutting down'
        return (f'busy: a plan is running (busy_policy {settings.busy_policy}, at most '
                f'{settings.capacity} admitted); try again later')

    # --- the worker thread -----------------------------------------------------------------------
    def _work(self) -> None:
        """Take the queued jobs in turn until the node stops."""
        try:  # the built-in models derived before the first request (it logs 'ready'); a
            # request that comes first waits within its own timeout (SolverProcess.plan)
            self._process.wait_ready(START_TIMEOUT, lambda: self._stopping or bool(self._queue))
        except (EOFError, OSError):
            pass  # it died starting: the first plan starts another and says so
        while True:
            with self._lock:
                self._lock.wait_for(lambda: self._queue or self._stopping)
                if self._stopping:
                    return
                job = self._running = self._queue.popleft()
            try:
                answer = self._answer(job, *self._solve(job))
            except Exception as exc:  # the last resort: log the trace, answer, stay up
                self.get_logger().error(f'plan failed unexpectedly:\n{traceback.format_exc()}')
                answer = self._error(job, ErrorCode.SOLVER_FAILED, f'internal error: {exc}')
            self._finish(job, answer)
            try:
                self._process.recycle_if_big()  # between plans, once the answer is out
            except OSError as exc:  # no new process: the next plan starts one, or says why
                self.get_logger().error(f'the solver process was not replaced: {exc}')
            with self._lock:
                self._running = None

    def _answer(self, job: Job, result: PlanResult, recording: str, warnings: list[str]):
        """The answer to ``job`` from its plan, and its log line (``job.summary``)."""
        answer = fill_answer(
            job.answer_type(), result,
            pose_map=job.plan.problem.system.pose_map(),
            frame_id=job.plan.frame_id,
            stamp=self.get_clock().now().to_msg(),
            warnings=warnings,
            recording=recording,
        )
        job.summary = (
            f'{job.kind} {job.plan.problem.system.name}: '
            f'{error_name(answer.error_code)} '
            f'(T = {result.terminal_time:.4g}, E = {result.energy:.4g}, '
            f'endpoint error = {result.endpoint_error:.3g}, {result.solve_seconds:.3f} s)'
            + (f': {answer.error_msg}' if answer.error_msg else '')
        )
        job.summarised = answer
        return answer

    def _solve(self, job: Job) -> tuple[PlanResult, str, list[str]]:
        """Plan ``job`` in the solver process, feeding the action and the recorder: the result,
        the recording's path and any warnings.

        Action feedback: the first and the last snapshot always, those in between at most one
        per ``feedback_period``, so that a client's progress ends at the final s.
        """
        goal_handle, settings = job.goal, job.settings

        def should_stop() -> bool:
            return self._stopping or (goal_handle is not None and goal_handle.is_cancel_requested)

        if job.sent is None and should_stop():  # cancelled as its turn came: never started
            return PlanResult(success=False, status=PlanStatus.CANCELLED,
                              message=NOT_STARTED), '', []
        warnings: list[str] = []
        recorder, recording = None, ''
        if job.plan.record or settings.record_by_default:
            recorder, recording = self._open_recorder(job.plan, settings, warnings)
        last_feedback = -float('inf')
        unsent: Snapshot | None = None

        def publish(snapshot: Snapshot, now: float) -> None:
            goal_handle.publish_feedback(
                feedback_from_snapshot(snapshot, now - job.t0, PlanMotionAction.Feedback))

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

        result = self._process.plan(job.plan.problem, timeout=job.plan.timeout,
                                    should_stop=should_stop,
                                    on_snapshot=on_snapshot if job.wants_snapshots else None,
                                    sent=job.sent)
        if unsent is not None and not self._stopping:
            publish(unsent, time.monotonic())  # the last snapshot, at the final s
        if recorder is not None:
            try:
                recorder.finish(result)
            except OSError as exc:
                recorder, recording = self._drop_recorder(recorder, exc, warnings)
            finally:
                if recorder is not None:
                    recorder.close()
        return result, recording, warnings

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
        except (OSError, RuntimeError, ValueError) as exc:  # RuntimeError: '~nosuchuser/'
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
        """Refuse new requests, answer every admitted one CANCELLED (the running plan and the
        queued alike), cancel the goals, kill the solver process (a plan has nothing worth a
        grace); idempotent and quick. :meth:`drain` then sends the answers."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
            jobs = [*self._queue, *([self._running] if self._running is not None else [])]
            self._queue.clear()
            self._lock.notify_all()
            for done in self._checks:  # a check still running is not waited for
                done.set_exception(_Stopped())
            self._checks.clear()
        self._checker.shutdown(wait=False, cancel_futures=True)
        # the node's own cancel first, so that a goal answered below finds it (_on_execute)
        if self._cancel_client.service_is_ready():
            self._cancelling = self._cancel_client.call_async(CancelGoal.Request())
        for job in jobs:
            self._finish(job, self._error(job, ErrorCode.CANCELLED, SHUTTING_DOWN))
        self._process.close(grace=0.0)

    def destroy_node(self) -> None:
        self.stop()
        self._action.destroy()
        super().destroy_node()


def drain(executor: SingleThreadedExecutor, timeout: float = DRAIN_TIMEOUT) -> bool:
    """After :meth:`PlannerNode.stop`: run the executor's callbacks and tasks until none is
    ready or waiting (every answer sent: a goal's result goes out in a task of its own after
    its callback), at most ``timeout`` s; True if it got there."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ran = False
        try:
            while True:  # one round: what is ready now, the tasks in progress included
                handler, _, _ = executor.wait_for_ready_callbacks(timeout_sec=0)
                handler()
                ran = True
        except (TimeoutException, ShutdownException, ExternalShutdownException):
            pass
        if not ran:
            return True
        time.sleep(0.001)
    return False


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
    """Spin the node until SIGINT or SIGTERM; the exit code.

    SIGINT and SIGTERM set a stop flag that the spin loop checks every ``SPIN_PERIOD``: rclpy's
    own signal handler (Jazzy 7.1) now and then fails to wake a spinning executor, which left
    the node running after SIGINT. At the stop every request and goal in flight is answered
    CANCELLED (:meth:`PlannerNode.stop`, :func:`drain`) before the node goes.
    """
    stop = threading.Event()
    for signum in STOP_SIGNALS:
        signal.signal(signum, lambda *_: stop.set())
    # Every thread started from here on (DDS's, the worker) inherits a mask that blocks the
    # stop signals, so they reach the main thread only: delivered to a DDS thread, a signal
    # interrupts its system call, and now and then the answers sent at the stop were lost
    # ('Failed to send result response').
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    node = executor = None
    code = 0
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = PlannerNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        while rclpy.ok() and not stop.is_set():
            try:
                executor.spin_once(timeout_sec=SPIN_PERIOD)
            except ExternalShutdownException:
                raise
            except Exception:  # the last resort: a callback's bug is logged, the node stays up
                node.get_logger().error(f'callback failed:\n{traceback.format_exc()}')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterException as exc:  # e.g. -p busy_policy:=often, or out of range
        print(f'{NODE_NAME}: {exc}', file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            node.stop()
            if executor is not None:
                drain(executor)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
