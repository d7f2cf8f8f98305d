"""Resource limits of the planner node, over the wire: a request over a limit is refused up front
(INVALID_REQUEST naming the limit), a request at the limit plans within its timeout, and the
node's memory stays bounded over 200 plans.

One node process for the module, started with small limits so that 'at the limit' is cheap.
"""
import math
import time

import pytest
import yaml
from action_msgs.msg import GoalStatus
from planner_harness import node_stats, parking_request, planner_fixtures

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from msg_adapters import ErrorCode

LIMITS = {'max_grid_points': 300, 'max_state_dimension': 4, 'max_s_max': 10.0,
          'max_timeout': 20.0, 'max_definition_length': 2000}
RESULT_TIMEOUT = 2  # seconds a finished goal's result is kept (the node's default: 60)


planner, client = planner_fixtures(
    'limits', default_grid_points=30, planning_timeout=20.0, busy_policy='reject',
    result_timeout=RESULT_TIMEOUT, **LIMITS)


def chain(n, extra=None):
    """An n-state chain of integrators with one control, as system_definition text."""
    states = [f'q{i}' for i in range(n)]
    system = {'states': states, 'controls': ['u'], 'drift': [*states[1:], 0],
              'inputs': [[0]] * (n - 1) + [[1]]}
    return yaml.safe_dump({**system, **(extra or {})})


def chain_request(n, **fields):
    request = PlanMotionService.Request(
        system_definition=chain(n), start=[0.0] * n, goal=[1.0] + [0.0] * (n - 1),
        terminal_time=2.0, grid_points=30)
    for name, value in fields.items():
        setattr(request, name, value)
    return request


def padded(text, length):
    """YAML ``text`` padded with a comment to exactly ``length`` characters."""
    text += '\n#'
    return text + 'x' * (length - len(text))


def _refused(answer, *names):
    assert answer.error_code == ErrorCode.INVALID_REQUEST, answer.error_msg
    for name in names:
        assert name in answer.error_msg, answer.error_msg
    assert 'over the limit' in answer.error_msg
    assert len(answer.path.poses) == 0 and math.isnan(answer.terminal_time)


# Over the limit, and with something else wrong that only a later check would see (a singular or
# unsafe system): the limit is what answers, before any parsing or planning.
UNSAFE = "__import__('os').system('true')"


def _over_grid_points():
    request = parking_request(grid_points=LIMITS['max_grid_points'] + 1)
    request.system_definition = chain(3, {'drift': [UNSAFE, 0, 0]})
    request.start, request.goal = [0.0] * 3, [1.0, 0.0, 0.0]
    return request, ('solver.grid_points', '300')


def _over_states():
    n = LIMITS['max_state_dimension'] + 1
    request = chain_request(n)
    request.system_definition = chain(n, {'drift': [UNSAFE] + [0] * (n - 1)})
    return request, ('system.states', '5 states', '4')


def _over_definition_length():
    request = chain_request(3)
    text = chain(3, {'drift': [UNSAFE, 0, 0]})
    request.system_definition = padded(text, LIMITS['max_definition_length'] + 1)
    return request, ('system_definition', '2001 characters', 'max_definition_length = 2000')


def _over_s_max():
    request = parking_request(grid_points=30, s_max=10.5)
    return request, ('solver.s_max', '10.5', 'limit 10')


def _over_timeout():
    request = parking_request(grid_points=30)
    request.timeout = 20.5
    return request, ('timeout', '20.5', 'max_timeout = 20')


def _huge_definition():
    request = chain_request(3)
    request.system_definition = '[' * 3_000_000  # 3 MB that YAML would recurse into
    return request, ('system_definition', 'max_definition_length')


OVER = {'grid points': _over_grid_points, 'state dimension': _over_states,
        'definition length': _over_definition_length, 's_max': _over_s_max,
        'timeout': _over_timeout, 'a 3 MB definition': _huge_definition}


@pytest.mark.parametrize('limit', OVER)
def test_a_request_over_a_limit_is_refused_up_front_naming_it(client, limit):
    request, names = OVER[limit]()
    _refused(client.call(request, timeout=30), *names)


def test_over_a_limit_is_refused_even_while_a_plan_runs_never_busy(client):
    long_request = parking_request(penalty=1e5, grid_points=300, s_max=10.0)  # ~5 s
    long_request.timeout = 3.0
    long_plan = client.service.call_async(long_request)
    try:
        time.sleep(0.5)
        busy = client.call(parking_request(grid_points=30), timeout=30)
        assert busy.error_code == ErrorCode.BUSY, busy.error_msg
        for limit in OVER:
            request, names = OVER[limit]()
            _refused(client.call(request, timeout=30), *names)
    finally:
        answer = client.result(long_plan, timeout=60)
    assert answer.error_code in (ErrorCode.TIMEOUT, ErrorCode.NONE), answer.error_msg


def _at_grid_points():
    return parking_request(grid_points=LIMITS['max_grid_points'])


def _at_states():
    return chain_request(LIMITS['max_state_dimension'])


def _at_definition_length():
    request = chain_request(3)
    request.system_definition = padded(request.system_definition,
                                       LIMITS['max_definition_length'])
    return request


def _at_s_max():
    return parking_request(grid_points=30, s_max=LIMITS['max_s_max'])


def _at_timeout():
    request = parking_request(grid_points=30)
    request.timeout = LIMITS['max_timeout']
    return request


AT = {'grid points': _at_grid_points, 'state dimension': _at_states,
      'definition length': _at_definition_length, 's_max': _at_s_max,
      'timeout': _at_timeout}


@pytest.mark.parametrize('limit', AT)
def test_a_request_at_a_limit_plans_within_its_timeout(client, limit):
    request = AT[limit]()
    request.timeout = request.timeout or 15.0
    t0 = time.monotonic()
    answer = client.call(request, timeout=request.timeout + 10)
    assert time.monotonic() - t0 < request.timeout + 5  # the timeout, the kill grace, DDS
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    assert answer.planning_time <= request.timeout
    assert len(answer.path.poses) >= (request.grid_points or 30)  # refined where needed


def _plan_by_service(client, request):
    answer = client.call(request)
    assert answer.error_code == ErrorCode.NONE, answer.error_msg


def _plan_by_action(client, goal):
    outcome = client.result(client.send_goal(goal).get_result_async())
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.error_msg


@pytest.mark.parametrize('how', ['service', 'action'])
def test_memory_stays_bounded_over_200_plans(client, planner, how):
    if how == 'service':
        request, plan = parking_request(grid_points=30), _plan_by_service
    else:
        request, plan = parking_request(PlanMotionAction.Goal, grid_points=30), _plan_by_action
    for _ in range(10):  # warm-up: the derivation cached, the allocators at their working size
        plan(client, request)
    before = node_stats(planner.process.pid)
    for _ in range(200):
        plan(client, request)
    after = node_stats(planner.process.pid)
    print(f'{how}: node RSS {before["rss_kb"] / 1024:.1f} -> {after["rss_kb"] / 1024:.1f} MiB, '
          f'solver process RSS {before["solver_rss_kb"] / 1024:.1f} -> '
          f'{after["solver_rss_kb"] / 1024:.1f} MiB, threads {before["threads"]} -> '
          f'{after["threads"]}, open files {before["fds"]} -> {after["fds"]}')
    assert after['solver_pids'] == before['solver_pids'], 'the solver process was replaced'
    assert after['rss_kb'] - before['rss_kb'] < 50 * 1024
    assert after['solver_rss_kb'] - before['solver_rss_kb'] < 50 * 1024
    assert after['threads'] == before['threads']
    assert after['fds'] == before['fds']


def test_a_finished_goals_result_is_dropped_after_result_timeout(client):
    # rclpy keeps every result 900 s by default: 600 goals grew the node by 20 MB. The node
    # keeps them result_timeout s.
    handle = client.send_goal(parking_request(PlanMotionAction.Goal, grid_points=30))
    assert client.result(handle.get_result_async()).status == GoalStatus.STATUS_SUCCEEDED
    time.sleep(RESULT_TIMEOUT + 1.5)
    assert client.result(handle.get_result_async()).status == GoalStatus.STATUS_UNKNOWN
