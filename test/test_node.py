"""The planner node as its own process, over real DDS on loopback: service, action, topics,
busy handling, malformed requests, shutdown.

One node process serves the whole module (``planner``); the test process talks to it through
one client node (``client``) inside one rclpy.init()/shutdown() pair.
"""
import math
import time
from itertools import cycle, islice
from pathlib import Path

import numpy as np
import pytest
import yaml
from action_msgs.msg import GoalStatus
from nav_msgs.msg import Path as PathMsg
from planner_harness import (
    LONG_SOLVER,
    MEDIUM_SOLVER,
    PARAMS_FILE,
    PlannerClient,
    big_definition_request,
    parking_request,
    planner_fixtures,
)
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from scipy.integrate import solve_ivp

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.msg import ControlTrajectory
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner.node import LATCHED, PARAMETERS
from msg_adapters import ErrorCode, arrays_from_path, arrays_from_trajectory

MAX_GRID_POINTS = 1200
MAX_STATES = 6
PAPER_T, PAPER_E = 1.4072, 21.1022
GOAL = np.array([0.0, 1.0, 0.0])


planner, client = planner_fixtures(
    'node', PARAMS_FILE, record=True, max_grid_points=MAX_GRID_POINTS,
    max_state_dimension=MAX_STATES, feedback_period=0.02, busy_policy='reject', queue_size=2)


def _check_parking(answer):
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    assert answer.terminal_time == pytest.approx(PAPER_T, rel=0.01)
    assert answer.energy == pytest.approx(PAPER_E, rel=0.02)


# --- (a) the parallel-parking plan ---------------------------------------------------------------
def test_parallel_parking_over_the_service(client):
    answer = client.call(parking_request())
    _check_parking(answer)
    assert answer.error_msg == '' and answer.recording == ''
    assert 0 < answer.endpoint_error < 0.1 and answer.planning_time > 0

    # The path: its last pose is the integrated end, within endpoint_error of the goal.
    path_time, positions, yaw = arrays_from_path(answer.path)
    assert answer.path.header.frame_id == 'map'
    end = np.array([positions[-1, 0], positions[-1, 1], yaw[-1]])
    assert np.max(np.abs(end - GOAL)) <= answer.endpoint_error + 1e-9
    assert np.all(positions[:, 2] == 0)

    # The trajectory: controls and states on the same true-time samples as the path's stamps.
    t, u, x = arrays_from_trajectory(answer.controls)
    assert list(answer.controls.state_names) == ['x', 'y', 'theta']
    assert list(answer.controls.control_names) == ['u']
    assert answer.controls.terminal_time == answer.terminal_time
    assert t[0] == 0 and t[-1] == pytest.approx(answer.terminal_time, abs=1e-9)
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(path_time, t, atol=2e-9)
    np.testing.assert_allclose(positions[:, :2], x[:, :2], atol=1e-12)

    # Applying the controls (linear in between samples) to the unicycle reproduces the path.
    def unicycle(s, state):
        return [math.cos(state[2]), math.sin(state[2]), np.interp(s, t, u[:, 0])]

    sol = solve_ivp(unicycle, (0.0, t[-1]), [0.0, 0.0, 0.0], t_eval=t, rtol=1e-10,
                    atol=1e-12, max_step=float(np.min(np.diff(t))))
    assert sol.success
    np.testing.assert_allclose(sol.y[:2].T, positions[:, :2], atol=1e-3)
    np.testing.assert_allclose(sol.y[2], np.unwrap(yaw), atol=1e-3)


# --- (b) the latched topics ----------------------------------------------------------------------
def test_a_subscriber_created_after_the_plan_still_gets_both_topics(client):
    answer = client.call(parking_request())
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    got = {}
    subs = [
        client.node.create_subscription(PathMsg, '/aghf_planner/path',
                                        lambda m: got.setdefault('path', m), LATCHED),
        client.node.create_subscription(ControlTrajectory, '/aghf_planner/control_trajectory',
                                        lambda m: got.setdefault('controls', m), LATCHED),
    ]
    try:
        assert client.spin_until(lambda: len(got) == 2, 15), f'received only {sorted(got)}'
    finally:
        for sub in subs:
            client.node.destroy_subscription(sub)
    assert got['path'] == answer.path
    assert got['controls'] == answer.controls


# --- (c) the action: feedback, cancel, timeout ---------------------------------------------------
def _goal(**solver):
    return parking_request(PlanMotionAction.Goal, **solver)


def test_action_feedback_decreases_and_the_goal_succeeds(client):
    feedback = []
    handle = client.send_goal(_goal(**MEDIUM_SOLVER), lambda m: feedback.append(m.feedback))
    assert handle.accepted
    outcome = client.result(handle.get_result_async())
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.error_msg
    assert outcome.result.error_code == ErrorCode.NONE
    assert outcome.result.terminal_time == pytest.approx(PAPER_T, rel=0.01)
    assert len(outcome.result.path.poses) >= MEDIUM_SOLVER['grid_points']
    assert len(feedback) >= 3
    flow = [f for f in feedback if f.stage == 0]  # the heat flow, then the tightening stages
    values = np.array([f.action_value for f in flow])
    assert np.all(np.diff(values) <= 1e-9 * values[:-1]), values
    assert np.all(np.diff([f.s for f in flow]) > 0)
    assert np.all(np.diff([f.elapsed for f in feedback]) >= 0)
    assert values[-1] < values[0] / 10
    stages = [f.stage for f in feedback if f.stage]
    assert stages == sorted(stages) and all(f.s == flow[-1].s for f in feedback if f.stage)
    if stages:  # the last is the last stage's (a plan that met the tolerance at once has none)
        assert feedback[-1].endpoint_error == pytest.approx(outcome.result.endpoint_error)


def test_action_cancel_during_the_flow_returns_cancelled_within_a_second(client):
    feedback = []
    handle = client.send_goal(_goal(**LONG_SOLVER), lambda m: feedback.append(m.feedback))
    assert handle.accepted
    result = handle.get_result_async()
    assert client.spin_until(lambda: len(feedback) >= 3 or result.done(), 60)
    assert not result.done(), 'the long plan ended before it could be cancelled'
    t0 = time.monotonic()
    handle.cancel_goal_async()
    outcome = client.result(result, timeout=10)
    assert time.monotonic() - t0 < 1.0
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert outcome.result.error_code == ErrorCode.CANCELLED
    assert 'cancel' in outcome.result.error_msg
    assert len(outcome.result.path.poses) == 0


@pytest.mark.parametrize('wait', [0.0, 0.005])
def test_a_goal_cancelled_as_it_starts_is_canceled_and_the_next_call_gets_its_own_plan(
        client, wait):
    # an idle node sends the goal to its solver process from the callback: the cancel must
    # reach that plan, and its answer must not be taken for the next request's
    handle = client.send_goal(_goal(**LONG_SOLVER))
    assert handle.accepted
    time.sleep(wait)
    handle.cancel_goal_async()
    outcome = client.result(handle.get_result_async(), timeout=30)
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert outcome.result.error_code == ErrorCode.CANCELLED
    request = parking_request()
    answer = client.call(request)
    _check_parking(answer)
    assert len(answer.path.poses) == request.grid_points != LONG_SOLVER['grid_points']


def test_a_tiny_timeout_returns_timeout(client):
    goal = _goal(**LONG_SOLVER)
    goal.timeout = 0.01
    handle = client.send_goal(goal)
    outcome = client.result(handle.get_result_async())
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert outcome.result.error_code == ErrorCode.TIMEOUT, outcome.result.error_msg
    assert 'time limit' in outcome.result.error_msg
    request = parking_request(**LONG_SOLVER)
    request.timeout = 0.01
    assert client.call(request).error_code == ErrorCode.TIMEOUT


# --- (d) two clients at once ---------------------------------------------------------------------
def _set_parameter(client, name, value):
    parameters = AsyncParameterClient(client.node, 'aghf_planner')
    assert parameters.wait_for_services(timeout_sec=10)
    (result,) = client.result(parameters.set_parameters([Parameter(name, value=value)])).results
    assert result.successful, result.reason


def _two_at_once(client):
    other = PlannerClient('aghf_test_client_2')
    try:
        assert other.service.wait_for_service(timeout_sec=30)
        futures = [c.service.call_async(parking_request(**MEDIUM_SOLVER))
                   for c in (client, other)]
        deadline = time.monotonic() + 60
        while not all(f.done() for f in futures):
            assert time.monotonic() < deadline, 'a client got no answer'
            for c in (client, other):
                c.executor.spin_once(timeout_sec=0.02)
        return [f.result() for f in futures]
    finally:
        other.destroy()


def test_two_concurrent_clients_get_answers_busy_under_reject(client):
    answers = _two_at_once(client)
    assert sorted(a.error_code for a in answers) == [ErrorCode.NONE, ErrorCode.BUSY]
    busy = next(a for a in answers if a.error_code == ErrorCode.BUSY)
    assert 'busy' in busy.error_msg and math.isnan(busy.terminal_time)
    _check_parking(next(a for a in answers if a.error_code == ErrorCode.NONE))


def test_an_accepted_goal_keeps_its_place_against_a_call_that_comes_right_after(client):
    # the goal takes its place when it is accepted, before its execute callback runs: the
    # call sent at once after it is the one answered BUSY (or planned, once the goal is done)
    for _ in range(8):
        goal = client.action.send_goal_async(_goal(**MEDIUM_SOLVER))
        call = client.service.call_async(parking_request(grid_points=30))
        handle = client.result(goal, timeout=30)
        assert handle.accepted
        outcome = client.result(handle.get_result_async(), timeout=60)
        answer = client.result(call, timeout=60)
        assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.error_msg
        assert answer.error_code in (ErrorCode.NONE, ErrorCode.BUSY), answer.error_msg


def test_a_definition_being_checked_does_not_hold_up_other_requests(client):
    # checking a long definition runs off the executor's thread: a request sent after it is
    # answered first. Both are refused: the long one for its start, known only once its
    # definition is parsed (about a second), the empty one at once.
    big_request = big_definition_request(MAX_STATES)
    big_request.start = [0.0] * (MAX_STATES + 1)
    big = client.service.call_async(big_request)
    small = client.service.call_async(PlanMotionService.Request())
    assert client.spin_until(lambda: big.done() or small.done(), 60)
    assert small.done() and not big.done()
    assert small.result().error_code == ErrorCode.INVALID_REQUEST
    answer = client.result(big, timeout=60)
    assert answer.error_code == ErrorCode.INVALID_REQUEST and 'start' in answer.error_msg


def test_two_concurrent_clients_both_planned_under_queue(client):
    _set_parameter(client, 'busy_policy', 'queue')
    try:
        for answer in _two_at_once(client):
            _check_parking(answer)
    finally:
        _set_parameter(client, 'busy_policy', 'reject')


def test_the_params_file_holds_every_parameter_at_its_default():
    data = yaml.safe_load(PARAMS_FILE.read_text())
    assert data == {'/**': {'ros__parameters': {
        name: default for name, default, *_ in PARAMETERS}}}


def test_docs_name_every_parameter_and_error_code():
    text = (PARAMS_FILE.parent.parent / 'docs' / 'node.md').read_text()
    for name, *_ in PARAMETERS:
        assert f'| `{name}` |' in text, name
    for code in ErrorCode:
        assert f'| `{code.name}` | {int(code)} |' in text, code.name


def test_the_node_runs_with_the_params_file_and_the_overrides(client):
    parameters = AsyncParameterClient(client.node, 'aghf_planner')
    assert parameters.wait_for_services(timeout_sec=10)
    names = ['max_grid_points', 'default_penalty', 'frame_id', 'busy_policy']
    values = client.result(parameters.get_parameters(names)).values
    assert [parameter_value_to_python(v) for v in values] == [
        MAX_GRID_POINTS, 1000.0, 'map', 'reject']


def test_an_unknown_busy_policy_is_refused(client):
    parameters = AsyncParameterClient(client.node, 'aghf_planner')
    assert parameters.wait_for_services(timeout_sec=10)
    future = parameters.set_parameters([Parameter('busy_policy', value='sometimes')])
    (result,) = client.result(future).results
    assert not result.successful and 'busy_policy' in result.reason


# --- (e) malformed requests ----------------------------------------------------------------------
UNICYCLE = {
    'states': ['x', 'y', 'theta'], 'controls': ['u'],
    'drift': ['cos(theta)', 'sin(theta)', 0], 'inputs': [[0], [0], [1]],
}


def _definition(request, system, n=3):
    request.system_definition = yaml.safe_dump(system)
    request.start, request.goal = [0.0] * n, [1.0] + [0.0] * (n - 1)


def _set(**fields):
    def change(request, _marker):
        for name, value in fields.items():
            setattr(request, name, value)
    return change


def _unsafe(request, marker):
    drift = [f"__import__('os').system('touch {marker}')", 'sin(theta)', 0]
    _definition(request, {**UNICYCLE, 'drift': drift})


def _too_many_states(request, _marker):
    n = MAX_STATES + 1
    states = [f'q{i}' for i in range(n)]
    _definition(request, {'states': states, 'controls': ['u'], 'drift': states[1:] + [0],
                          'inputs': [[0]] * (n - 1) + [[1]]}, n)


def _singular(request, _marker):
    _definition(request, {**UNICYCLE, 'complement': [['cos(theta)', 0], ['sin(theta)', 0],
                                                     [0, 0]]})


# kind: (change to the parking request, error code, what the message must name)
MALFORMED = {
    'start_free of the wrong length': (_set(start_free=[True, False]),
                                       ErrorCode.INVALID_REQUEST, 'start_free'),
    'goal_free of the wrong length': (_set(goal_free=[False] * 4),
                                      ErrorCode.INVALID_REQUEST, 'goal_free'),
    'goal of the wrong length': (_set(goal=[0.0, 1.0]), ErrorCode.INVALID_REQUEST, 'goal'),
    'NaN in start': (_set(start=[0.0, math.nan, 0.0]), ErrorCode.INVALID_REQUEST, 'start[1]'),
    'inf in goal': (_set(goal=[math.inf, 1.0, 0.0]), ErrorCode.INVALID_REQUEST, 'goal[0]'),
    'inf terminal_time': (_set(terminal_time=math.inf), ErrorCode.INVALID_REQUEST,
                          'terminal_time'),
    'zero terminal_time': (_set(terminal_time=0.0), ErrorCode.INVALID_REQUEST,
                           'terminal_time'),
    'negative terminal_time': (_set(terminal_time=-1.0), ErrorCode.INVALID_REQUEST,
                               'terminal_time'),
    'NaN penalty': (_set(penalty=math.nan), ErrorCode.INVALID_REQUEST, 'solver.penalty'),
    'negative timeout': (_set(timeout=-1.0), ErrorCode.INVALID_REQUEST, 'timeout'),
    'zero initial_scale': (_set(initial_scale=[0.0, 1.0]), ErrorCode.INVALID_REQUEST,
                           'initial_scale'),
    'unknown system': (_set(system='warp_drive'), ErrorCode.UNKNOWN_SYSTEM, 'warp_drive'),
    'unsafe expression': (_unsafe, ErrorCode.INVALID_SYSTEM, 'drift'),
    'grid points over the limit': (_set(grid_points=MAX_GRID_POINTS + 1),
                                   ErrorCode.INVALID_REQUEST, 'solver.grid_points'),
    'too many states': (_too_many_states, ErrorCode.INVALID_REQUEST, 'system.states'),
    'bad YAML': (_set(system_definition='states: [x, y\ncontrols: {'),
                 ErrorCode.INVALID_REQUEST, 'system_definition'),
    'YAML that is not a mapping': (_set(system_definition='- x\n- y\n'),
                                   ErrorCode.INVALID_SYSTEM, 'system_definition'),
    'singular F-bar': (_singular, ErrorCode.INVALID_SYSTEM, 'F_bar'),
}


def _malformed(kind, marker):
    change, code, field = MALFORMED[kind]
    request = parking_request()
    change(request, marker)
    return request, code, field


def _check_refused(answer, code, field):
    assert (answer.error_code, field) == (code, field), answer.error_msg
    assert field in answer.error_msg
    assert '\n' not in answer.error_msg and 'Traceback' not in answer.error_msg
    assert len(answer.path.poses) == 0 and math.isnan(answer.terminal_time)


@pytest.mark.parametrize('kind', MALFORMED)
def test_a_malformed_request_gets_its_error_code(client, tmp_path, kind):
    marker = tmp_path / 'pwned'
    request, code, field = _malformed(kind, marker)
    _check_refused(client.call(request, timeout=30), code, field)
    assert not marker.exists()


def test_fifty_malformed_requests_in_a_row_then_a_good_plan(client, planner, tmp_path):
    marker = tmp_path / 'pwned'
    for kind in islice(cycle(MALFORMED), 50):
        request, code, field = _malformed(kind, marker)
        _check_refused(client.call(request, timeout=30), code, field)
    assert not marker.exists()
    _check_parking(client.call(parking_request()))
    assert planner.alive()
    assert 'Traceback' not in planner.output()


def test_the_action_answers_malformed_goals_with_their_error_code(client):
    goal = _goal()
    goal.system = 'warp_drive'
    handle = client.send_goal(goal)
    assert handle.accepted
    outcome = client.result(handle.get_result_async())
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert outcome.result.error_code == ErrorCode.UNKNOWN_SYSTEM
    assert 'warp_drive' in outcome.result.error_msg


def test_recording_never_fails_the_plan(client):
    request = parking_request()
    request.record = True
    answer = client.call(request)
    _check_parking(answer)
    if answer.recording:  # the recorder exists: its file is there
        assert Path(answer.recording).is_file()
    else:  # it does not, or failed: the plan says so and stands
        assert 'record' in answer.error_msg


def test_an_unwritable_recording_dir_never_fails_the_plan(client, tmp_path):
    _set_parameter(client, 'recording_dir', str(tmp_path / 'missing'))
    request = parking_request()
    request.record = True
    answer = client.call(request)
    _check_parking(answer)
    assert answer.recording == '' and 'record' in answer.error_msg


# --- last: shutdown ------------------------------------------------------------------------------
def test_sigint_stops_the_node_promptly_and_cleanly_even_mid_plan(client, planner):
    feedback = []
    handle = client.send_goal(_goal(**LONG_SOLVER), lambda m: feedback.append(m.feedback))
    assert handle.accepted
    assert client.spin_until(lambda: feedback, 30)
    t0 = time.monotonic()
    assert planner.stop() == 0, planner.output()
    assert time.monotonic() - t0 < 5
    assert 'Traceback' not in planner.output()
