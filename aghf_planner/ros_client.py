"""A Python client of the planner node (:class:`PlannerClient`, its answers as :class:`Plan`) and
``aghf-plan-client``, the command line on top of it: ask a running planner node for a plan, over
the service or the action.

    aghf-plan-client [PROBLEM.yaml | --example NAME] [--action] [--timeout S] [--save plan.json]
                     [--record] [--wait S] [--frame-id F] [--planner /aghf_planner]

The request is built from the problem file by :mod:`msg_adapters` (the problem-file format of
``aghf-plan``; only penalty, grid_points and s_max of its solver settings travel). Prints the
error code name, T, E and the endpoint error. Exit codes: 0 planned, 1 the node answered with an
error, 2 bad input or usage, 3 the node is not available (or went away). Errors are one line on
stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.action import ActionClient
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner.errors import ProblemError
from aghf_planner.problem import EXAMPLES, read_problem_file
from aghf_planner.result import finite_or_none, plan_numbers
from msg_adapters import (
    ErrorCode,
    arrays_from_path,
    arrays_from_trajectory,
    error_name,
    request_from_mapping,
)

PROG = 'aghf-plan-client'
# While waiting for the answer, a server that stays out of the graph this long has gone away.
GONE_AFTER = 5.0
# Seconds between two looks at which servers hold the request (see _Servers).
SERVER_CHECK_PERIOD = 1.0
# Seconds past a plan's own time limit that a client waits for its answer.
ANSWER_MARGIN = 60.0
# Seconds a client spins, once it has first discovered the node, before it says ready: the node
# must match this client's reader as well, and an answer it sends first (rmw_fastrtps waits
# about 0.1 s for the match) can be lost on a loaded machine (once in a full test run).
DISCOVERY_SETTLE = 0.25


class ClientError(Exception):
    """A failure worth one line on stderr; ``code`` is the exit code."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for every bad input
        raise ClientError(message)


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``aghf-plan-client``."""
    p = _Parser(prog=PROG, description='Plan a motion with a running aghf_planner node.')
    p.add_argument('problem', nargs='?', help='problem file (YAML, the aghf-plan format)')
    p.add_argument('--example', choices=sorted(EXAMPLES), help='send a built-in example')
    p.add_argument('--action', action='store_true',
                   help='use the action (progress feedback, Ctrl-C cancels) not the service')
    p.add_argument('--timeout', type=float, default=0.0,
                   help="the node's wall-clock limit for this plan, seconds (0: node default)")
    p.add_argument('--save', metavar='FILE', help='write the answer as JSON to FILE')
    p.add_argument('--record', action='store_true', help='ask the node to record the flow')
    p.add_argument('--frame-id', default='', help="frame of the path (default: the node's)")
    p.add_argument('--wait', type=float, default=10.0,
                   help='seconds to wait for the node to be available (default 10)')
    p.add_argument('--planner', default='/aghf_planner',
                   help='the node: its service is PLANNER/plan, its action PLANNER/plan_motion')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


def load_mapping(args: argparse.Namespace) -> dict[str, Any]:
    """The problem mapping of the problem file or the example."""
    if bool(args.problem) == bool(args.example):
        raise ClientError('give a problem file or --example NAME (one of the two)')
    if args.example:
        return EXAMPLES[args.example]
    data = read_problem_file(args.problem)
    if not isinstance(data, dict):
        raise ClientError(f'{args.problem}: expected a mapping with system, start, goal, ...')
    return data


class Progress:
    """A one-line text progress bar from the action's feedback (s on a log scale to s_max)."""

    WIDTH = 30

    def __init__(self, s_max: float, stream=sys.stderr, enabled: bool = True):
        self.s_max = s_max
        self.stream = stream
        self.enabled = enabled
        self.tty = stream.isatty()
        self.count = 0

    def __call__(self, fb: Any) -> None:
        self.count += 1
        if not self.enabled:
            return
        line = f's = {fb.s:<9.3g} action = {fb.action_value:<10.5g} {fb.elapsed:6.2f} s'
        if self.s_max > 0:
            frac = 0.0 if fb.s <= 0 else min(max((math.log10(fb.s / self.s_max) + 6) / 6, 0), 1)
            filled = round(frac * self.WIDTH)
            line = f'[{"#" * filled}{"." * (self.WIDTH - filled)}] {line}'
        self.stream.write(('\r' + line) if self.tty else line + '\n')
        self.stream.flush()

    def done(self) -> None:
        if self.enabled and self.tty and self.count:
            self.stream.write('\n')
            self.stream.flush()
            self.count = 0


class _Servers:
    """Which servers (DDS readers of the service's request topic) had the request.

    A planner node that is killed stays in the graph until its DDS lease runs out (about 20 s),
    and one restarted under the same name makes the service ready again, though the request is
    lost with the old process: waiting on ``is_ready`` alone would then wait for ever. So the
    readers present when the request went out are remembered; once none of them is left, the
    server that had the request has gone away, whoever else has appeared. (The request topic's
    name is the DDS mangling of rmw_fastrtps and rmw_cyclonedds; with none found, the check is
    off.)
    """

    def __init__(self, node, service_name: str) -> None:
        self._node = node
        self._topic = f'rq/{service_name.lstrip("/")}Request'
        self.had_request = self._gids()
        self._checked = time.monotonic()

    def _gids(self) -> frozenset[bytes]:
        try:
            infos = self._node.get_subscriptions_info_by_topic(self._topic, no_mangle=True)
        except Exception:  # an rmw without this name or call: no check
            return frozenset()
        return frozenset(bytes(info.endpoint_gid) for info in infos)

    def gone(self) -> bool:
        """True once none of the servers that had the request is in the graph."""
        now = time.monotonic()
        if not self.had_request or now - self._checked < SERVER_CHECK_PERIOD:
            return False
        self._checked = now
        return not (self.had_request & self._gids())


@dataclass(frozen=True)
class Plan:
    """A planner node's answer (service Response or action Result) as plain numbers and arrays.

    ``time`` (K), ``states`` (K x n) and ``controls`` (K x m) are the control trajectory in true
    time; ``path_positions`` (K x 3) and ``path_yaw`` (K) the path's poses. ``status`` is the
    action goal's final status (action_msgs/GoalStatus), None over the service; ``message`` is
    the answer as received.
    """

    error_code: int
    error_msg: str
    terminal_time: float
    energy: float
    endpoint_error: float
    planning_time: float
    recording: str
    frame_id: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    time: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    path_time: np.ndarray
    path_positions: np.ndarray
    path_yaw: np.ndarray
    clearance: float = math.nan
    status: int | None = None
    message: Any = None

    @property
    def success(self) -> bool:
        return self.error_code == ErrorCode.NONE

    @property
    def error_name(self) -> str:
        return error_name(self.error_code)

    @classmethod
    def from_answer(cls, answer: Any, status: int | None = None) -> Plan:
        """The Plan of a PlanMotion Response or Result message."""
        trajectory = answer.controls
        if trajectory.points:
            time_, controls, states = arrays_from_trajectory(trajectory)
        else:  # an error answer: no samples (and maybe no names)
            time_ = np.zeros(0)
            controls = np.zeros((0, len(trajectory.control_names)))
            states = np.zeros((0, len(trajectory.state_names)))
        path_time, positions, yaw = arrays_from_path(answer.path)
        return cls(
            error_code=int(answer.error_code), error_msg=answer.error_msg,
            terminal_time=answer.terminal_time, energy=answer.energy,
            endpoint_error=answer.endpoint_error, planning_time=answer.planning_time,
            recording=answer.recording, frame_id=answer.path.header.frame_id,
            state_names=tuple(answer.controls.state_names),
            control_names=tuple(answer.controls.control_names),
            time=time_, states=states, controls=controls,
            path_time=path_time, path_positions=positions, path_yaw=yaw,
            # Distance to the nearest obstacle, in answers that carry it (obstacle planning).
            clearance=float(getattr(answer, 'clearance', math.nan)),
            status=status, message=answer,
        )

    @classmethod
    def rejected(cls, message: str, status: int | None = None) -> Plan:
        """The Plan of a goal the node rejected (it is busy, or shutting down): BUSY."""
        return cls.from_answer(PlanMotionAction.Result(
            error_code=ErrorCode.BUSY, error_msg=message, terminal_time=math.nan,
            energy=math.nan, endpoint_error=math.nan), status)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (non-finite numbers as None), the numbers spelled as in
        ``PlanResult.to_dict``."""
        return {
            **plan_numbers(self.success, self.terminal_time, self.energy, self.endpoint_error),
            'error_code': self.error_code, 'error_name': self.error_name,
            'error_msg': self.error_msg, 'planning_time': self.planning_time,
            'clearance': finite_or_none(self.clearance),
            'recording': self.recording, 'frame_id': self.frame_id,
            'state_names': list(self.state_names), 'control_names': list(self.control_names),
            'time': self.time.tolist(), 'states': self.states.tolist(),
            'controls': self.controls.tolist(),
            'path': {'time': self.path_time.tolist(), 'positions': self.path_positions.tolist(),
                     'yaw': self.path_yaw.tolist()},
        }


# The client's request queues: as deep as the node's (a burst of answers is not dropped).
CLIENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)


class PlanTask:
    """One plan over the action (:meth:`PlannerClient.plan_async`): its feedback as it comes,
    :meth:`cancel`, and its :class:`Plan` once :meth:`done`."""

    def __init__(self, client: PlannerClient, goal: Any, on_feedback) -> None:
        self._client = client
        self._result = None  # future of the result, once accepted
        self._cancel_wanted = self._cancel_sent = False
        self._on_feedback = on_feedback
        self.feedback: list[Any] = []  # every feedback message (s, action_value, elapsed)
        # The future of the goal handle.
        self._sent = client.action.send_goal_async(goal, feedback_callback=self._feedback)
        self._sent.add_done_callback(self._on_response)

    def _feedback(self, message: Any) -> None:
        self.feedback.append(message.feedback)
        if self._on_feedback is not None:
            self._on_feedback(message.feedback)

    def _on_response(self, _sent=None) -> None:
        """Once accepted: ask for the result (and send a cancel asked for before); idempotent
        (the done callback runs in a later turn of the executor than the future completes)."""
        handle = self.goal_handle
        if handle is None or not handle.accepted:
            return
        if self._result is None:
            self._result = handle.get_result_async()
        if self._cancel_wanted and not self._cancel_sent:
            self._cancel_sent = True
            handle.cancel_goal_async()

    @property
    def goal_handle(self):
        """The goal handle (None until the node has answered the goal request)."""
        return self._sent.result() if self._sent.done() else None

    @property
    def accepted(self) -> bool | None:
        """True once the node accepted the goal, False if it rejected it (BUSY), None before."""
        handle = self.goal_handle
        return None if handle is None else bool(handle.accepted)

    def done(self) -> bool:
        """True once the answer (or the rejection) is here; spins the client once."""
        self._client.spin_once(0.0)
        return self.finished

    @property
    def finished(self) -> bool:
        """True once the answer (or the rejection) is here (without spinning)."""
        if not self._sent.done():
            return False
        self._on_response()
        return not self.accepted or self._result.done()

    def cancel(self) -> None:
        """Ask the node to cancel the plan (also before the goal is accepted); the answer then
        comes as usual, CANCELLED unless the plan had already ended."""
        self._cancel_wanted = True
        self._on_response()

    def result(self, timeout: float | None = None) -> Plan:
        """Spin until the answer is here and return it; ClientError (exit code 3) when the node
        goes away or ``timeout`` s pass first."""
        client, name = self._client, self._client.action_name
        client.wait_for(self._sent, 'goal response', timeout, client.action.server_is_ready,
                        _Servers(client.node, f'{name}/_action/send_goal'))
        self._on_response()
        if not self.accepted:
            return Plan.rejected('the planner rejected the goal (it is busy or shutting down); '
                                 'try again later')
        outcome = client.wait_for(self._result, 'result', timeout, client.action.server_is_ready,
                                  _Servers(client.node, f'{name}/_action/get_result'))
        return Plan.from_answer(outcome.result, outcome.status)


class PlannerClient:
    """A Python client of a planner node, after nav2_simple_commander's navigator::

        rclpy.init()
        client = PlannerClient()               # planner '/aghf_planner'
        client.wait_until_ready(timeout=10)
        plan = client.plan({'system': 'unicycle', 'start': [0, 0, 0], 'goal': [0, 1, 0]})
        print(plan.error_name, plan.terminal_time, plan.controls.shape)
        task = client.plan_async(problem, feedback=lambda f: print(f.s))   # the action
        task.cancel()                          # or client.cancel()
        plan = task.result()                   # CANCELLED, or the plan if it ended first

    A problem is a mapping in the problem-file format of ``aghf-plan`` (a system name or
    definition, start, goal, ... and solver: penalty, grid_points, s_max), or a ready
    PlanMotion request / goal message. The client has its own node and a single-threaded
    executor that only its calls spin; call rclpy.init() first.
    """

    def __init__(self, planner: str = '/aghf_planner', *, node_name: str = 'aghf_plan_client',
                 node=None) -> None:
        self.own_node = node is None
        self.node = rclpy.create_node(node_name) if node is None else node
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.planner = planner
        self.service = self.node.create_client(PlanMotionService, f'{planner}/plan',
                                               qos_profile=CLIENT_QOS)
        self.action = ActionClient(self.node, PlanMotionAction, f'{planner}/plan_motion',
                                   goal_service_qos_profile=CLIENT_QOS,
                                   result_service_qos_profile=CLIENT_QOS,
                                   cancel_service_qos_profile=CLIENT_QOS)
        self.action_name = self.node.resolve_service_name(f'{planner}/plan_motion')
        self._task: PlanTask | None = None
        self._settled = False  # discovery has settled once (wait_until_ready)

    # --- readiness and spinning ----------------------------------------------------------------
    def wait_until_ready(self, timeout: float = 10.0, *, action: bool = True,
                         service: bool = True, settle: float = DISCOVERY_SETTLE) -> bool:
        """True once the node's service and action (those asked for) are discovered, and, the
        first time (again after the node was gone), ``settle`` s more (:data:`DISCOVERY_SETTLE`:
        discovery both ways), even past ``timeout``: cut short, a request found the node not
        yet matched to this client's answer reader, and rclpy dropped its answer ('failed to
        send response (timeout)')."""
        deadline = time.monotonic() + timeout
        while True:
            ok = ((not service or self.service.service_is_ready())
                  and (not action or self.action.server_is_ready()))
            if ok:
                if not self._settled:  # within the timeout
                    self._settled = True
                    self.spin_for(settle)
                return True
            self._settled = False  # gone (or not yet there): settle again once it is back
            if time.monotonic() >= deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)

    def spin_for(self, seconds: float) -> None:
        """Spin this client's executor for ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(deadline - time.monotonic(), 0)))

    def spin_once(self, timeout: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def wait_for(self, future, what: str, limit: float | None, is_ready=None,
                 servers: _Servers | None = None) -> Any:
        """Spin until ``future`` is done; ClientError (code 3) if the server leaves the graph
        (or is replaced by another, see :class:`_Servers`) or ``limit`` s pass first."""
        start = last_seen = time.monotonic()
        while not future.done():
            self.executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if is_ready is None or is_ready():
                last_seen = now
            elif now - last_seen > GONE_AFTER:
                raise ClientError(f'the planner node went away while waiting for the {what}', 3)
            if servers is not None and servers.gone():
                raise ClientError(f'the planner node went away while waiting for the {what} '
                                  '(it stopped, or was restarted: the request is lost)', 3)
            if limit is not None and now - start > limit:
                raise ClientError(f'no {what} from the planner node within {limit:g} s', 3)
        return future.result()

    # --- plans ---------------------------------------------------------------------------------
    def request(self, problem: Any, kind: type, **fields: Any) -> Any:
        """The request (or goal) message of ``problem``: a mapping, or a message as it is."""
        if isinstance(problem, (PlanMotionService.Request, PlanMotionAction.Goal)):
            return problem
        return request_from_mapping(problem, kind, **fields)

    def plan(self, problem: Any, *, timeout: float = 0.0, action: bool = False,
             feedback: Callable[[Any], None] | None = None, wait: float | None = None,
             **fields: Any) -> Plan:
        """Plan ``problem`` and return the answer (over the service, or the action).

        ``timeout``: the node's wall-clock limit for this plan (0: the node's default); the
        client waits for the answer ``wait`` s (default: ``timeout`` + 60 s, or for ever with
        timeout 0) and raises ClientError (code 3) past it or when the node goes away.
        ``fields``: frame_id, record (see msg_adapters.request_from_mapping).
        """
        limit = wait if wait is not None else (timeout + ANSWER_MARGIN if timeout > 0 else None)
        if action or feedback is not None:
            return self.plan_async(problem, timeout=timeout, feedback=feedback,
                                   **fields).result(limit)
        request = self.request(problem, PlanMotionService.Request, timeout=timeout, **fields)
        future = self.service.call_async(request)
        answer = self.wait_for(future, 'answer', limit, self.service.service_is_ready,
                               _Servers(self.node, self.service.service_name))
        return Plan.from_answer(answer)

    def plan_async(self, problem: Any, *, timeout: float = 0.0,
                   feedback: Callable[[Any], None] | None = None, **fields: Any) -> PlanTask:
        """Send ``problem`` as an action goal and return its :class:`PlanTask` at once;
        ``feedback`` gets each feedback message (s, action_value, elapsed) while the task is
        spun (by its ``done()`` or ``result()``)."""
        goal = self.request(problem, PlanMotionAction.Goal, timeout=timeout, **fields)
        self._task = PlanTask(self, goal, feedback)
        return self._task

    def cancel(self) -> None:
        """Cancel the last plan sent with :meth:`plan_async` (nothing if there is none)."""
        if self._task is not None:
            self._task.cancel()

    def destroy(self) -> None:
        """Destroy the client's entities (and its node, if it made it)."""
        self.action.destroy()
        self.node.destroy_client(self.service)
        self.executor.shutdown()
        if self.own_node:
            self.node.destroy_node()


# --- aghf-plan-client --------------------------------------------------------------------------
def summary(plan: Plan) -> str:
    """The line a person reads after a plan."""
    return (f'{plan.error_name}: T = {plan.terminal_time:.6g} s  '
            f'E = {plan.energy:.6g}  endpoint error = {plan.endpoint_error:.3g}  '
            f'({len(plan.time)} samples, planned in {plan.planning_time:.3f} s)'
            + (f'  clearance = {plan.clearance:.3g}' if math.isfinite(plan.clearance) else ''))


def run(argv: Sequence[str]) -> int:
    """The client's body; returns the exit code."""
    args = build_parser().parse_args(remove_ros_args(list(argv))[1:])
    if not (math.isfinite(args.timeout) and args.timeout >= 0):
        raise ClientError('--timeout: must be a number of seconds >= 0 (0: the node default)')
    if not (math.isfinite(args.wait) and args.wait >= 0):
        raise ClientError('--wait: must be a number of seconds >= 0')
    mapping = load_mapping(args)
    kind = PlanMotionAction.Goal if args.action else PlanMotionService.Request
    request = request_from_mapping(mapping, kind, timeout=args.timeout, frame_id=args.frame_id,
                                   record=args.record)
    limit = args.timeout + ANSWER_MARGIN if args.timeout > 0 else None
    # Ctrl-C is Python's KeyboardInterrupt, so the action goal can still be cancelled.
    rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.NO)
    try:
        client = PlannerClient(args.planner)
        if not client.wait_until_ready(args.wait, action=args.action, service=not args.action):
            what = (f'action {args.planner}/plan_motion' if args.action
                    else f'service {args.planner}/plan')
            raise ClientError(
                f'the planner node is not available: no {what} within {args.wait:g} s (is '
                'aghf-planner-node running, on the same ROS_DOMAIN_ID?)', 3)
        if args.action:
            plan = _plan_with_progress(client, request, args, limit)
        else:
            plan = client.plan(request, wait=limit)
        client.destroy()
    finally:
        rclpy.try_shutdown()
    if args.save:
        out = Path(args.save)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(plan.to_dict(), indent=1))
        except OSError as exc:
            raise ClientError(f'--save {out}: {exc.strerror}') from None
    if plan.error_code in (ErrorCode.NONE, ErrorCode.NOT_CONVERGED):
        print(summary(plan))
    if plan.error_code != ErrorCode.NONE:
        raise ClientError(f'{plan.error_name}: {plan.error_msg}', 1)
    if plan.error_msg:
        print(f'{PROG}: note: {plan.error_msg}', file=sys.stderr)
    if plan.recording:
        print(f'recording: {plan.recording}')
    return 0


def _plan_with_progress(client: PlannerClient, goal: Any, args: argparse.Namespace,
                        limit: float | None) -> Plan:
    """The action's plan with a progress bar; Ctrl-C cancels the goal (and is re-raised)."""
    progress = Progress(goal.s_max, enabled=not args.quiet)
    task = client.plan_async(goal, feedback=progress)
    try:
        return task.result(limit)
    except KeyboardInterrupt:
        progress.done()
        print(f'{PROG}: cancelling ...', file=sys.stderr)
        task.cancel()
        deadline = time.monotonic() + 3.0
        while not task.done() and time.monotonic() < deadline:
            client.spin_once(0.05)
        raise
    finally:
        progress.done()


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: one line and a non-zero exit on any error."""
    try:
        code = run(sys.argv if argv is None else [PROG, *argv])
    except (ClientError, ProblemError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        code = getattr(exc, 'code', 2)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    sys.exit(code)


if __name__ == '__main__':
    main()
