"""``aghf-plan-client``: ask a running planner node for a plan, over the service or the action.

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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.action import ActionClient
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner.errors import ProblemError
from aghf_planner.problem import EXAMPLES, read_problem_file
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

    def __call__(self, feedback_msg: Any) -> None:
        fb = feedback_msg.feedback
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


def _wait(executor: SingleThreadedExecutor, future, is_ready, what: str,
          limit: float | None, servers: _Servers | None = None) -> Any:
    """Spin until ``future`` is done; raise if the server leaves the graph (or is replaced by
    another, see :class:`_Servers`) or time runs out."""
    start = last_seen = time.monotonic()
    while not future.done():
        executor.spin_once(timeout_sec=0.2)
        now = time.monotonic()
        if is_ready():
            last_seen = now
        elif now - last_seen > GONE_AFTER:
            raise ClientError(f'the planner node went away while waiting for the {what}', 3)
        if servers is not None and servers.gone():
            raise ClientError(f'the planner node went away while waiting for the {what} (it '
                              'stopped, or was restarted: the request is lost)', 3)
        if limit is not None and now - start > limit:
            raise ClientError(f'no {what} from the planner node within {limit:g} s', 3)
    return future.result()


def _call_service(node, executor, request, args, limit):
    client = node.create_client(PlanMotionService, f'{args.planner}/plan')
    if not client.wait_for_service(timeout_sec=args.wait):
        raise _unavailable(f'service {args.planner}/plan', args.wait)
    future = client.call_async(request)
    servers = _Servers(node, client.service_name)
    return _wait(executor, future, client.service_is_ready, 'answer', limit, servers)


def _call_action(node, executor, goal, args, limit):
    client = ActionClient(node, PlanMotionAction, f'{args.planner}/plan_motion')
    if not client.wait_for_server(timeout_sec=args.wait):
        raise _unavailable(f'action {args.planner}/plan_motion', args.wait)
    progress = Progress(goal.s_max, enabled=not args.quiet)
    action = node.resolve_service_name(f'{args.planner}/plan_motion/_action')
    sent = client.send_goal_async(goal, feedback_callback=progress)
    handle = _wait(executor, sent, client.server_is_ready, 'goal response', limit,
                   _Servers(node, f'{action}/send_goal'))
    if not handle.accepted:
        raise ClientError(f'{error_name(ErrorCode.BUSY)}: the planner rejected the goal '
                          '(it is busy); try again later', 1)
    try:
        result = handle.get_result_async()
        answer = _wait(executor, result, client.server_is_ready, 'result', limit,
                       _Servers(node, f'{action}/get_result'))
    except KeyboardInterrupt:
        progress.done()
        print(f'{PROG}: cancelling ...', file=sys.stderr)
        cancel = handle.cancel_goal_async()
        rclpy.spin_until_future_complete(node, cancel, executor=executor, timeout_sec=3.0)
        raise
    progress.done()
    return answer.result


def _unavailable(what: str, wait: float) -> ClientError:
    return ClientError(
        f'the planner node is not available: no {what} within {wait:g} s (is aghf-planner-node '
        'running, on the same ROS_DOMAIN_ID?)', 3)


def answer_dict(answer: Any) -> dict[str, Any]:
    """The answer (service Response or action Result) as plain JSON-able data."""
    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    time_, controls, states = arrays_from_trajectory(answer.controls)
    path_time, positions, yaw = arrays_from_path(answer.path)
    return {
        'success': answer.error_code == ErrorCode.NONE,
        'error_code': int(answer.error_code),
        'error_name': error_name(answer.error_code),
        'error_msg': answer.error_msg,
        'terminal_time': num(answer.terminal_time),
        'energy': num(answer.energy),
        'endpoint_error': num(answer.endpoint_error),
        'planning_time': answer.planning_time,
        'recording': answer.recording,
        'frame_id': answer.path.header.frame_id,
        'state_names': list(answer.controls.state_names),
        'control_names': list(answer.controls.control_names),
        'time': time_.tolist(),
        'states': states.tolist(),
        'controls': controls.tolist(),
        'path': {'time': path_time.tolist(), 'positions': positions.tolist(),
                 'yaw': yaw.tolist()},
    }


def summary(answer: Any) -> str:
    """The line a person reads after a plan."""
    return (f'{error_name(answer.error_code)}: T = {answer.terminal_time:.6g} s  '
            f'E = {answer.energy:.6g}  endpoint error = {answer.endpoint_error:.3g}  '
            f'({len(answer.controls.points)} samples, planned in {answer.planning_time:.3f} s)'
            + (f'  clearance = {answer.clearance:.3g}' if math.isfinite(answer.clearance) else ''))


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
    limit = args.timeout + 60.0 if args.timeout > 0 else None
    # Ctrl-C is Python's KeyboardInterrupt, so the action goal can still be cancelled.
    rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('aghf_plan_client')
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        call = _call_action if args.action else _call_service
        answer = call(node, executor, request, args, limit)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    if args.save:
        out = Path(args.save)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(answer_dict(answer), indent=1))
        except OSError as exc:
            raise ClientError(f'--save {out}: {exc.strerror}') from None
    if answer.error_code in (ErrorCode.NONE, ErrorCode.NOT_CONVERGED):
        print(summary(answer))
    if answer.error_code != ErrorCode.NONE:
        raise ClientError(f'{error_name(answer.error_code)}: {answer.error_msg}', 1)
    if answer.error_msg:
        print(f'{PROG}: note: {answer.error_msg}', file=sys.stderr)
    if answer.recording:
        print(f'recording: {answer.recording}')
    return 0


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
