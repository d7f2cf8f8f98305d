"""The planner node as a ROS user meets it, each over real DDS on loopback with a node process of
its own: every request answered (at shutdown, in a burst, cancelled in the queue), feedback that
ends at the final s, bounded log lines, and the shipped parameters file under any namespace.
"""
import re
import signal
import time
from pathlib import Path

import pytest
import rclpy
from action_msgs.msg import GoalStatus
from planner_harness import (
    LONG_SOLVER,
    PARAMS_FILE,
    PlannerClient,
    PlannerProcess,
    big_definition_request,
    parking_mapping,
    parking_request,
    planner_fixtures,
)
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_planner import load_problem, plan
from aghf_planner.node import NODE_NAME
from msg_adapters import ErrorCode

# The node must be gone this soon after SIGINT/SIGTERM, idle or mid-plan (issue 11).
SHUTDOWN_WITHIN = 0.5
BURST = 50


@pytest.fixture
def rclpy_context(ros_env):
    rclpy.init()
    yield
    rclpy.try_shutdown()


def _goal(**solver):
    return parking_request(PlanMotionAction.Goal, **solver)


def _started(process: PlannerProcess, client: PlannerClient) -> None:
    client.wait_for_planner(process)


def _admitted(process: PlannerProcess) -> int:
    return len(re.findall(r'\]: (?:request|goal) \S+ admitted', process.output()))


def _set(client: PlannerClient, name: str, value, node: str = f'/{NODE_NAME}') -> None:
    parameters = AsyncParameterClient(client.node, node)
    assert parameters.wait_for_services(timeout_sec=10)
    (result,) = client.result(parameters.set_parameters([Parameter(name, value=value)])).results
    assert result.successful, result.reason


def _wait_exit(process: PlannerProcess, timeout: float = 10.0) -> float:
    """Seconds until the node process exits (polled every 5 ms); the test fails past timeout."""
    t0 = time.monotonic()
    while process.alive():
        assert time.monotonic() - t0 < timeout, 'the node did not exit'
        time.sleep(0.005)
    return time.monotonic() - t0


# --- shutdown ------------------------------------------------------------------------------------
@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGINT], ids=['SIGTERM', 'SIGINT'])
def test_shutdown_mid_plan_answers_running_queued_and_waiting_cancelled(
        ros_env, rclpy_context, tmp_path, signum):
    node = PlannerProcess(ros_env, tmp_path / 'node.log', PARAMS_FILE, busy_policy='queue',
                          queue_size=2, feedback_period=0.02)
    client = PlannerClient()
    try:
        _started(node, client)
        feedback = []
        running = client.send_goal(_goal(**LONG_SOLVER), lambda m: feedback.append(m))
        assert running.accepted
        running_result = running.get_result_async()
        assert client.spin_until(lambda: feedback, 60), node.output()
        queued = client.send_goal(_goal(**LONG_SOLVER))
        assert queued.accepted
        queued_result = queued.get_result_async()
        waiting = client.service.call_async(parking_request(**LONG_SOLVER))
        assert client.spin_until(lambda: _admitted(node) == 3, 30), node.output()
        assert not (running_result.done() or queued_result.done() or waiting.done())

        node.process.send_signal(signum)
        seconds = _wait_exit(node)
        futures = [running_result, queued_result, waiting]
        assert client.spin_until(lambda: all(f.done() for f in futures), 10), (
            f'unanswered after {signum.name}: '
            f'{[n for n, f in zip(("running", "queued", "waiting"), futures) if not f.done()]}'
            f'\n{node.output()}')
    finally:
        client.destroy()
        node.stop()
    assert seconds < SHUTDOWN_WITHIN, f'{seconds:.3f} s to exit after {signum.name}'
    assert node.process.returncode == 0, node.output()
    for outcome in (running_result.result(), queued_result.result()):
        assert outcome.status == GoalStatus.STATUS_CANCELED
        assert outcome.result.error_code == ErrorCode.CANCELLED
        assert 'shutting down' in outcome.result.error_msg
    answer = waiting.result()
    assert answer.error_code == ErrorCode.CANCELLED and 'shutting down' in answer.error_msg
    assert 'Traceback' not in node.output()


def test_shutdown_while_a_definition_is_checked_answers_it_cancelled_and_exits_promptly(
        ros_env, rclpy_context, tmp_path):
    node = PlannerProcess(ros_env, tmp_path / 'node.log', PARAMS_FILE)
    client = PlannerClient()
    try:
        _started(node, client)
        checked = client.service.call_async(big_definition_request(12, 4))  # ~2 s to check
        client.spin_until(lambda: False, 0.3)  # the node is checking it now
        assert not checked.done()
        node.process.send_signal(signal.SIGINT)
        seconds = _wait_exit(node)
        assert client.spin_until(checked.done, 10), node.output()
    finally:
        client.destroy()
        node.stop()
    assert seconds < SHUTDOWN_WITHIN, f'{seconds:.3f} s to exit after SIGINT'
    answer = checked.result()
    assert answer.error_code == ErrorCode.CANCELLED and 'shutting down' in answer.error_msg
    assert node.process.returncode == 0 and 'Traceback' not in node.output(), node.output()


@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGINT], ids=['SIGTERM', 'SIGINT'])
def test_an_idle_node_exits_promptly(ros_env, rclpy_context, tmp_path, signum):
    node = PlannerProcess(ros_env, tmp_path / 'node.log', PARAMS_FILE)
    client = PlannerClient()
    try:
        _started(node, client)
        assert client.plan(parking_mapping()).success  # warm: the solver process has planned
        node.process.send_signal(signum)
        seconds = _wait_exit(node)
    finally:
        client.destroy()
        node.stop()
    assert seconds < SHUTDOWN_WITHIN, f'{seconds:.3f} s to exit after {signum.name}'
    assert node.process.returncode == 0 and 'Traceback' not in node.output(), node.output()


def test_the_client_lets_discovery_settle_once_before_its_first_request(
        ros_env, rclpy_context, tmp_path):
    # Discovered by the client is not yet discovered by the node: wait_until_ready spins the
    # settle time once, after the first discovery, and not again.
    node = PlannerProcess(ros_env, tmp_path / 'node.log', PARAMS_FILE)
    client = PlannerClient()
    try:
        assert client.spin_until(client.service.service_is_ready, 30), node.output()
        t0 = time.monotonic()
        assert client.wait_until_ready(30, settle=0.4), node.output()
        first = time.monotonic() - t0
        t0 = time.monotonic()
        assert client.wait_until_ready(30, settle=0.4)
        again = time.monotonic() - t0
        assert first >= 0.4 > again, (first, again)
        assert client.plan(parking_mapping()).success
    finally:
        client.destroy()
        node.stop()


def test_the_settle_is_not_cut_short_by_a_short_timeout(ros_env, rclpy_context, tmp_path):
    # once discovered, the first wait settles in full even past its own timeout: cut short, a
    # first request could find the node not yet matched to the client's answer reader, and
    # its answer was dropped ('failed to send response (timeout)'; a hung test in CI)
    node = PlannerProcess(ros_env, tmp_path / 'node.log', PARAMS_FILE)
    client = PlannerClient()
    try:
        assert client.spin_until(
            lambda: client.service.service_is_ready() and client.action.server_is_ready(), 30)
        t0 = time.monotonic()
        assert client.wait_until_ready(0.01, settle=0.4), node.output()
        assert time.monotonic() - t0 >= 0.4
        assert client.plan(parking_mapping()).success
    finally:
        client.destroy()
        node.stop()


def test_a_request_while_the_solver_process_starts_waits_only_its_own_timeout(
        ros_env, rclpy_context, tmp_path):
    # With the model cache off the solver process derives every built-in model (seconds)
    # before it says ready: a request meanwhile is answered at its own timeout, not after that.
    node = PlannerProcess({**ros_env, 'AGHF_MODEL_CACHE': 'off'}, tmp_path / 'node.log',
                          PARAMS_FILE)
    client = PlannerClient()
    try:
        assert client.wait_until_ready(30, settle=0.0), node.output()  # at once: no settling
        assert not re.search(r'solver process \d+ ready', node.output()), 'started too fast'
        request = parking_request()
        request.timeout = 0.5
        answer, waited = client.timed_call(request)
        assert answer.error_code == ErrorCode.TIMEOUT, answer.error_msg
        assert 'while the solver process was starting' in answer.error_msg
        assert waited < request.timeout + 1.5, f'answered after {waited:.1f} s'
        assert client.plan(parking_mapping()).success  # and the next plan, once it is ready
    finally:
        client.destroy()
        node.stop()
    assert 'Traceback' not in node.output()


# --- the parameters file under a namespace -------------------------------------------------------
def test_a_namespaced_renamed_node_takes_the_shipped_params_file(ros_env, rclpy_context,
                                                                 tmp_path):
    text = PARAMS_FILE.read_text()
    assert text.count('\n/**:\n') == 1  # the key that makes it apply to any name
    changed = tmp_path / 'params.yaml'
    changed.write_text(text.replace('frame_id: map', 'frame_id: robot1_map')
                       .replace('max_grid_points: 2000', 'max_grid_points: 777'))
    node = PlannerProcess(ros_env, tmp_path / 'node.log', changed, namespace='/robot1',
                          name='planner')
    client = PlannerClient('aghf_ns_client', planner='/robot1/planner')
    try:
        _started(node, client)
        parameters = AsyncParameterClient(client.node, '/robot1/planner')
        assert parameters.wait_for_services(timeout_sec=10)
        values = client.result(parameters.get_parameters(['frame_id', 'max_grid_points'])).values
        assert [parameter_value_to_python(v) for v in values] == ['robot1_map', 777]
        answer = client.plan(parking_mapping())
        assert answer.success and answer.frame_id == 'robot1_map'
        over = client.plan(parking_mapping(grid_points=778))
        assert over.error_code == ErrorCode.INVALID_REQUEST and '777' in over.error_msg
    finally:
        client.destroy()
        node.stop()


# --- one node for the rest -----------------------------------------------------------------------
def _start_in_folder(env, folder: Path) -> PlannerProcess:
    """recording_dir relative to the node's folder: the answers must name absolute paths."""
    return PlannerProcess(env, folder / 'node.log', PARAMS_FILE, queue_size=2,
                          recording_dir='.', cwd=folder)


planner, client = planner_fixtures('lifecycle', start=_start_in_folder)


def test_the_parking_plan_sends_its_first_and_last_snapshot_as_feedback(client):
    # The shipped feedback_period (0.1 s) is longer than the whole plan (about 50 ms).
    reference = []
    expected = plan(load_problem(parking_mapping()), on_snapshot=reference.append)
    assert expected.success and len(reference) >= 2
    task = client.plan_async(parking_mapping())
    answer = task.result(60)
    assert answer.success, answer.error_msg
    assert answer.status == GoalStatus.STATUS_SUCCEEDED
    assert len(task.feedback) >= 2
    assert task.feedback[0].s == 0.0
    assert task.feedback[-1].s == pytest.approx(reference[-1].s, rel=1e-12)
    assert task.feedback[-1].s == pytest.approx(expected.stats['s_final'], rel=1e-12)
    assert task.feedback[-1].action_value == pytest.approx(reference[-1].action, rel=1e-9)
    # The last is the last tightening stage: its number, penalty, grid and endpoint error.
    last = task.feedback[-1]
    assert last.stage == reference[-1].stage == len(expected.stats['stages']) - 1 >= 1
    assert last.grid_points == len(expected.time) and last.penalty == reference[-1].penalty
    assert last.endpoint_error == pytest.approx(expected.endpoint_error, rel=1e-9)


def test_a_recording_is_named_by_its_absolute_path(client, planner):
    answer = client.plan(parking_mapping(), record=True)
    assert answer.success, answer.error_msg
    if not answer.recording:  # no recorder in this environment: the plan says why
        assert 'record' in answer.error_msg
        return
    recording = Path(answer.recording)
    assert recording.is_absolute() and recording.suffix == '.mcap', answer.recording
    assert recording.parent == planner.log.parent and recording.is_file()


def _burst(client: PlannerClient, count: int):
    """``count`` service calls and ``count`` goals sent at once: every answer's code name."""
    calls = [client.service.call_async(parking_request()) for _ in range(count)]
    tasks = [client.plan_async(parking_mapping()) for _ in range(count)]
    assert client.spin_until(lambda: all(c.done() for c in calls)
                             and all(t.finished for t in tasks), 120), (
        f'{sum(not c.done() for c in calls)} calls, '
        f'{sum(not t.finished for t in tasks)} goals unanswered')
    return ([ErrorCode(c.result().error_code).name for c in calls],
            [t.result(10).error_name for t in tasks])


@pytest.mark.parametrize('policy', ['reject', 'queue'])
def test_a_burst_of_fifty_calls_and_fifty_goals_is_answered_every_one(client, planner, policy):
    _set(client, 'busy_policy', policy)
    try:
        calls, goals = _burst(client, BURST)
    finally:
        _set(client, 'busy_policy', 'reject')
    assert len(calls) == len(goals) == BURST
    answers = calls + goals
    assert set(answers) <= {'NONE', 'BUSY'}, answers
    # Capacity is 1 (reject) or 3 (queue): some are planned, most refused.
    assert 'NONE' in answers and 'BUSY' in answers
    assert 'Traceback' not in planner.output()


def test_a_goal_cancelled_in_the_queue_never_starts(client, planner):
    _set(client, 'busy_policy', 'queue')
    try:
        running = client.plan_async(parking_mapping(**LONG_SOLVER))
        assert client.spin_until(lambda: running.feedback, 60), planner.output()
        queued = client.plan_async(parking_mapping())
        assert client.spin_until(lambda: queued.accepted is not None, 30)
        assert queued.accepted
        queued.cancel()
        answer = queued.result(30)
        assert not running.finished, 'the running plan ended before the queued was answered'
        running.cancel()
        assert running.result(30).error_code == ErrorCode.CANCELLED
    finally:
        _set(client, 'busy_policy', 'reject')
    assert answer.status == GoalStatus.STATUS_CANCELED
    assert answer.error_code == ErrorCode.CANCELLED
    assert answer.error_msg == 'cancelled before planning began'
    assert answer.time.size == 0


def test_a_goal_cancelled_in_a_queue_that_holds_a_call_leaves_the_call_its_turn(client, planner):
    # once a dead node: looking for the goal in the queue compared it with a call's None
    _set(client, 'busy_policy', 'queue')
    try:
        before = _admitted(planner)
        running = client.plan_async(parking_mapping(**LONG_SOLVER))
        assert client.spin_until(lambda: running.feedback, 60), planner.output()
        call = client.service.call_async(parking_request())
        queued = client.plan_async(parking_mapping())
        assert client.spin_until(lambda: _admitted(planner) == before + 3, 30), planner.output()
        queued.cancel()
        answer = queued.result(30)
        assert not call.done() and not running.finished
        running.cancel()
        assert running.result(30).error_code == ErrorCode.CANCELLED
        assert client.spin_until(call.done, 60)
    finally:
        _set(client, 'busy_policy', 'reject')
    assert (answer.status, answer.error_msg) == (GoalStatus.STATUS_CANCELED,
                                                 'cancelled before planning began')
    assert call.result().error_code == ErrorCode.NONE, call.result().error_msg
    assert planner.alive() and 'Traceback' not in planner.output()


def test_a_busy_goal_with_a_huge_system_name_leaves_one_short_log_line(client, planner):
    running = client.plan_async(parking_mapping(**LONG_SOLVER))
    assert client.spin_until(lambda: running.feedback, 60), planner.output()
    before = len(planner.output())
    goal = _goal()
    goal.system = 'x' * 2_000_000
    refused = client.plan_async(goal)
    answer = refused.result(30)
    running.cancel()
    running.result(30)
    assert answer.error_code == ErrorCode.BUSY
    assert client.spin_until(lambda: 'rejected' in planner.output()[before:], 10)
    added = planner.output()[before:]
    assert len(added) < 4000, f'{len(added)} characters logged'
    line = next(x for x in added.splitlines() if 'rejected' in x)
    assert 'xxxx' in line and len(line) < 400
