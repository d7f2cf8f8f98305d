"""Faults injected into a running planner node, over the wire: the node SIGKILLed and restarted
while clients wait, its solver process killed mid-plan, recording folders that are missing or
unwritable, cancels and timeouts (also in a step the core cannot interrupt), and numerical
faults (singular F-bar, a diverging flow, an unreachable goal).

Each ends in a definite answer with the right code and a message that says what to change; no
client hangs, no worker is left running, and the node (or its successor) plans again.
"""
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from action_msgs.msg import GoalStatus
from planner_harness import (
    LONG_SOLVER,
    ROOT,
    PlannerProcess,
    child_pids,
    node_stats,
    parking_mapping,
    parking_request,
    planner_fixtures,
)
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from system_zoo import dense_column

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner import PlanStatus, load_problem
from aghf_planner.solver_process import KILL_GRACE, SolverProcess
from msg_adapters import ErrorCode

PARAMETERS = {'default_grid_points': 30, 'feedback_period': 0.02, 'busy_policy': 'reject'}
# A plan that runs for a while (about 5 s on an idle machine, far longer than the waits below).
LONG = {**LONG_SOLVER}


class Planner:
    """The module's node process, which a test may kill and replace."""

    def __init__(self, env, folder):
        self.env, self.folder, self.count = env, folder, 0
        self.process = self.start()

    def start(self):
        self.count += 1
        self.process = PlannerProcess(self.env, self.folder / f'node{self.count}.log',
                                      recording_dir=str(self.folder), **PARAMETERS)
        return self.process

    @property
    def pid(self):
        return self.process.process.pid

    def alive(self) -> bool:
        return self.process.alive()

    def output(self) -> str:
        return self.process.output()

    def stop(self) -> int:
        return self.process.stop()


planner, client = planner_fixtures('faults', start=Planner)


def _plans(client, **solver):
    answer = client.call(parking_request(grid_points=30, **solver), timeout=60)
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    return answer


def _solver_pid(planner):
    """The pid of the node's solver process (started at once, so always there)."""
    deadline = time.monotonic() + 10
    while not (pids := child_pids(planner.pid)):
        assert time.monotonic() < deadline, 'the node has no solver process'
        time.sleep(0.1)
    (pid,) = pids
    return pid


def _back_to(planner, baseline, within=10.0):
    """The node's stats once its thread count is back at ``baseline`` (or after ``within`` s)."""
    deadline = time.monotonic() + within
    while True:
        stats = node_stats(planner.pid)
        if stats['threads'] <= baseline['threads'] or time.monotonic() > deadline:
            return stats
        time.sleep(0.1)


def _cancel_a_long_goal(client):
    """A long goal, cancelled once it gives feedback (a service call in between finds the node
    busy); the outcome."""
    feedback = []
    handle = client.send_goal(parking_request(PlanMotionAction.Goal, **LONG),
                              lambda m: feedback.append(m))
    assert handle.accepted
    result = handle.get_result_async()
    assert client.spin_until(lambda: len(feedback) >= 2 or result.done(), 60)
    assert not result.done(), 'the long plan ended before it could be cancelled'
    assert client.call(parking_request(grid_points=30)).error_code == ErrorCode.BUSY
    client.result(handle.cancel_goal_async(), timeout=10)
    return client.result(result, timeout=10)


@pytest.fixture
def baseline(client, planner):
    """The node's stats before a test; after it, the same thread count and one solver process.

    The node's threads (its one worker and rclpy's own) all run from its
    start, so its thread count is constant: any growth is a leak."""
    _plans(client)
    stats = node_stats(planner.pid)
    yield stats
    after = _back_to(planner, stats)
    assert after['threads'] == stats['threads'], 'a worker thread was left running'
    assert len(after['solver_pids']) == 1, after['solver_pids']


def _set_parameter(client, name, value):
    parameters = AsyncParameterClient(client.node, 'aghf_planner')
    assert parameters.wait_for_services(timeout_sec=10)
    (result,) = client.result(parameters.set_parameters([Parameter(name, value=value)])).results
    assert result.successful, result.reason


# --- numerical faults ---------------------------------------------------------------------------
def _definition_request(system, start, goal, **fields):
    request = PlanMotionService.Request(system_definition=yaml.safe_dump(system), start=start,
                                        goal=goal, terminal_time=1.0)
    for name, value in fields.items():
        setattr(request, name, value)
    return request


def test_a_singular_f_bar_on_the_initial_curve_is_invalid_system_saying_where(client):
    system = {'states': ['x', 'y'], 'controls': ['u'], 'drift': [0, 0], 'inputs': [[0], [1]],
              'complement': [['x'], [0]]}
    answer = client.call(_definition_request(system, [-1.0, 0.0], [1.0, 0.0], grid_points=101))
    assert answer.error_code == ErrorCode.INVALID_SYSTEM, answer.error_msg
    message = answer.error_msg
    assert 'singular' in message and 'initial curve' in message
    assert 't = 0.5' in message and 'x=0' in message  # where: the middle of the straight line
    assert 'complement' in message  # what to change
    assert math.isnan(answer.terminal_time) and not answer.path.poses


def test_a_diverging_flow_is_solver_failed_saying_what_to_change(client):
    system = {'states': ['x', 'y'], 'controls': ['u'], 'drift': ['exp(x**2)*y', 0],
              'inputs': [[0], [1]]}
    request = _definition_request(system, [0.0, 0.0], [6.0, 0.0], grid_points=30,
                                  penalty=1e6)
    request.timeout = 50.0
    answer = client.call(request, timeout=70)
    assert answer.error_code == ErrorCode.SOLVER_FAILED, answer.error_msg
    assert 'diverged' in answer.error_msg and 'penalty' in answer.error_msg
    assert math.isnan(answer.terminal_time) and not answer.path.poses


def test_a_path_that_blows_up_in_finite_time_says_what_to_change(client):
    # x' = x**5 from x = 1 blows up at t = 1/4, inside T = 1.
    system = {'states': ['x', 'y'], 'controls': ['u'], 'drift': ['x**5', 0],
              'inputs': [[0], [1]]}
    answer = client.call(_definition_request(system, [1.0, 0.0], [10.0, 0.0], grid_points=30))
    assert answer.error_code == ErrorCode.SOLVER_FAILED, answer.error_msg
    assert any(word in answer.error_msg for word in ('terminal_time', 'penalty', 'goal')), (
        answer.error_msg)


@pytest.mark.parametrize('drift, goal', [('exp(exp(x))', 3.0), ('log(x)', 1.0)],
                         ids=['overflow', 'domain'])
def test_a_path_leaving_the_domain_of_the_drift_is_not_an_internal_error(client, drift, goal):
    system = {'states': ['x', 'y'], 'controls': ['u'], 'drift': [drift, 0],
              'inputs': [[0], [1]]}
    start = [0.5 if drift == 'log(x)' else 0.0, 0.0]
    answer = client.call(_definition_request(system, start, [goal, 0.0], grid_points=30))
    assert answer.error_code in (ErrorCode.SOLVER_FAILED, ErrorCode.INVALID_SYSTEM)
    assert 'internal error' not in answer.error_msg, answer.error_msg


def test_an_unreachable_goal_in_the_fixed_time_is_not_converged_naming_terminal_time(client):
    request = PlanMotionService.Request(system='unicycle', start=[0.0, 0.0, 0.0],
                                        goal=[5.0, 0.0, 0.0], terminal_time=1.0, grid_points=30)
    answer = client.call(request)
    assert answer.error_code == ErrorCode.NOT_CONVERGED, answer.error_msg
    assert 'misses the goal' in answer.error_msg
    assert 'terminal_time' in answer.error_msg and 'free_terminal_time' in answer.error_msg
    assert answer.endpoint_error > 1 and len(answer.path.poses) >= 30  # the path still comes


# --- recording folders ---------------------------------------------------------------------------
@pytest.mark.parametrize('where', ['missing', 'under a file', 'in an unknown home'])
def test_a_missing_or_unwritable_recording_dir_gives_a_plan_with_a_warning(client, tmp_path,
                                                                           where):
    folder = {'missing': str(tmp_path / 'missing'),
              'under a file': str(tmp_path / 'afile' / 'sub'),
              'in an unknown home': '~aghf_no_such_user_xyz/rec'}[where]  # expanduser fails
    (tmp_path / 'afile').write_text('a regular file: no folder can be made under it\n')
    _set_parameter(client, 'recording_dir', folder)
    try:
        request = parking_request(grid_points=30)
        request.record = True
        answer = client.call(request)
        after = client.call(parking_request(grid_points=40))  # its own plan, not the one before
    finally:
        _set_parameter(client, 'recording_dir', str(tmp_path))
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    assert answer.recording == '' and len(answer.path.poses) == 30
    assert 'not recorded' in answer.error_msg and folder in answer.error_msg
    assert not Path(folder).exists()
    assert after.error_code == ErrorCode.NONE and len(after.path.poses) == 40, after.error_msg


# --- cancels and timeouts leave no worker running ------------------------------------------------
def test_a_cancelled_goal_leaves_no_worker_and_the_next_plan_works(client, planner, baseline):
    solver = _solver_pid(planner)
    outcome = _cancel_a_long_goal(client)
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert outcome.result.error_code == ErrorCode.CANCELLED
    assert _back_to(planner, baseline)['threads'] == baseline['threads']
    assert _solver_pid(planner) == solver  # the flow stopped by itself: nothing was killed
    _plans(client)


def test_a_timed_out_plan_leaves_no_worker_and_the_next_plan_works(client, planner, baseline):
    solver = _solver_pid(planner)
    request = parking_request(**LONG)
    request.timeout = 0.3
    answer = client.call(request, timeout=30)
    assert answer.error_code == ErrorCode.TIMEOUT, answer.error_msg
    assert 'time limit' in answer.error_msg
    assert _back_to(planner, baseline)['threads'] == baseline['threads']
    assert _solver_pid(planner) == solver
    _plans(client)


# A step the core cannot interrupt: sympy deriving a 16-state system whose one input column is
# dense in the state (seconds of symbolic work in one call; bench/bench_derivation.py).
STUCK_N = 16


STUCK_SYSTEM = dense_column(STUCK_N)


def _stuck_request(kind=PlanMotionService.Request):
    return kind(system_definition=yaml.safe_dump(STUCK_SYSTEM), start=[0.0] * STUCK_N,
                goal=[0.1] + [0.0] * (STUCK_N - 1), terminal_time=1.0, grid_points=30)


def test_the_core_itself_stops_a_plan_at_its_time_limit():
    # In a SolverProcess, so that the test cannot hang: the process is killed 2 s after the
    # limit and says so; the core, stopping by itself, says where it was. (A goal of 1 would
    # put a midpoint of the straight line on the pole: not finite, refused at once.)
    problem = load_problem({'system': {'states': ['x', 'y'], 'controls': ['u'],
                                       'drift': ['1/x', 0], 'inputs': [[0], [1]]},
                            'start': [-1.0, 0.0], 'goal': [1.1, 0.0], 'terminal_time': 1.0,
                            # scipy's flow, whose one step through the pole runs long
                            'solver': {'grid_points': 30, 'coarse_grid_points': 0}})
    solver = SolverProcess()
    try:
        warm = solver.plan(load_problem(parking_mapping(grid_points=30)), timeout=60.0)
        assert warm.status == PlanStatus.CONVERGED, warm.message  # started, ready
        result = solver.plan(problem, timeout=2.0)
    finally:
        solver.close()
    assert result.status == PlanStatus.TIMEOUT
    assert result.message in ('the time limit ran out during the flow',
                              'the time limit ran out while tightening the plan'), result.message


def test_a_problem_sent_at_once_is_planned_and_cancelled_as_one_sent_by_plan():
    # send_if_ready: None until the process has said it is ready; then the plan runs while the
    # caller goes on, a cancel reaches it, and the next plan gets its own answer, not the
    # cancelled one's
    small, large = (load_problem(parking_mapping(grid_points=n)) for n in (30, 1000))
    solver = SolverProcess()
    try:
        assert solver.send_if_ready(small, timeout=60.0, snapshots=False) is None
        assert solver.plan(small, timeout=60.0).status == PlanStatus.CONVERGED  # now ready
        sent = solver.send_if_ready(small, timeout=60.0, snapshots=False)
        assert sent is not None
        planned = solver.plan(small, timeout=60.0, sent=sent)
        sent = solver.send_if_ready(large, timeout=60.0, snapshots=True)
        assert sent is not None
        cancelled = solver.plan(large, timeout=60.0, sent=sent, should_stop=lambda: True,
                                on_snapshot=lambda _snapshot: None)
        after = solver.plan(small, timeout=60.0)
    finally:
        solver.close()
    assert planned.status == PlanStatus.CONVERGED and len(planned.time) == 30
    assert cancelled.status == PlanStatus.CANCELLED, cancelled.message
    assert after.status == PlanStatus.CONVERGED and len(after.time) == 30


def test_a_plan_sent_but_never_collected_does_not_answer_the_next_one():
    # a caller that sends a problem and then fails before it reads the answer: the next plan
    # must get its own answer (the stale process is replaced), not the stale one
    small, other = (load_problem(parking_mapping(grid_points=n)) for n in (30, 40))
    solver = SolverProcess()
    try:
        assert solver.plan(small, timeout=60.0).status == PlanStatus.CONVERGED  # ready now
        assert solver.send_if_ready(small, timeout=60.0, snapshots=False) is not None
        assert solver.send_if_ready(other, timeout=60.0, snapshots=False) is None  # one at a time
        after = solver.plan(other, timeout=60.0)
    finally:
        solver.close()
    assert after.status == PlanStatus.CONVERGED and len(after.time) == 40, after.message


def _cpu_seconds(pid):
    with open(f'/proc/{pid}/stat') as stat:
        fields = stat.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _no_busy_solver_and_the_next_plan_works(client, planner, old, baseline):
    """One solver process, idle: the old one (which stopped by itself) or a fresh one (the old
    one killed); the node's threads back to the baseline, and a plan that works."""
    pid = _solver_pid(planner)
    if pid == old:
        used = _cpu_seconds(pid)
        time.sleep(1.0)
        assert _cpu_seconds(pid) - used < 0.2, 'the solver process still computes'
    else:
        assert not os.path.exists(f'/proc/{old}'), 'the overrunning solver process still runs'
    assert _back_to(planner, baseline)['threads'] == baseline['threads']
    _plans(client)


def test_a_timeout_in_a_step_the_core_cannot_interrupt_is_answered_and_its_worker_killed(
        client, planner, baseline):
    solver = _solver_pid(planner)
    request = _stuck_request()
    request.timeout = 1.0
    answer, waited = client.timed_call(request)
    assert answer.error_code == ErrorCode.TIMEOUT, answer.error_msg
    assert 'time limit' in answer.error_msg and 'timeout' in answer.error_msg
    assert waited < request.timeout + KILL_GRACE + 5, f'answered after {waited:.1f} s'
    _no_busy_solver_and_the_next_plan_works(client, planner, solver, baseline)


def test_a_cancel_in_a_step_the_core_cannot_interrupt_is_answered_and_its_worker_killed(
        client, planner, baseline):
    solver = _solver_pid(planner)
    handle = client.send_goal(_stuck_request(PlanMotionAction.Goal))
    assert handle.accepted
    result = handle.get_result_async()
    assert not client.spin_until(result.done, 1.5), 'the stuck plan ended at once'
    t0 = time.monotonic()
    client.result(handle.cancel_goal_async(), timeout=10)
    outcome = client.result(result, timeout=30)
    assert time.monotonic() - t0 < KILL_GRACE + 5
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert outcome.result.error_code == ErrorCode.CANCELLED, outcome.result.error_msg
    _no_busy_solver_and_the_next_plan_works(client, planner, solver, baseline)


def test_a_solver_process_killed_mid_plan_is_solver_failed_and_the_next_plan_works(
        client, planner, baseline):
    solver = _solver_pid(planner)
    future = client.service.call_async(parking_request(**LONG))
    assert not client.spin_until(future.done, 1.0)
    os.kill(solver, signal.SIGKILL)
    answer = client.result(future, timeout=30)
    assert answer.error_code == ErrorCode.SOLVER_FAILED, answer.error_msg
    assert 'solver process died' in answer.error_msg and 'signal 9' in answer.error_msg
    assert planner.process.alive()
    _plans(client)
    assert _solver_pid(planner) != solver


# --- last: the node SIGKILLed and restarted while clients wait -----------------------------------
def _plan_client(env, *args):
    """``aghf-plan-client`` as its own process (a long parking plan, no timeout of its own)."""
    return subprocess.Popen([sys.executable, '-m', 'aghf_planner.ros_client', *args],
                            env=env, cwd=ROOT, stdin=subprocess.DEVNULL, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_sigkill_and_restart_while_clients_wait_gives_them_errors_then_plans_again(
        client, planner, tmp_path):
    _set_parameter(client, 'busy_policy', 'queue')  # all three wait: one plans, two queue
    admitted = planner.process.output().count(' admitted: ')
    problem = tmp_path / 'long.yaml'
    problem.write_text(yaml.safe_dump(parking_mapping(**LONG)))
    waiting = {kind: _plan_client(planner.env, str(problem), '--wait', '30', '--quiet',
                                  *(['--action'] if kind == 'action' else []))
               for kind in ('service', 'action')}
    in_process = client.service.call_async(parking_request(**LONG))
    old, solver = planner.process, _solver_pid(planner)
    deadline = time.monotonic() + 60
    while old.output().count(' admitted: ') < admitted + 3:  # one plans, two wait their turn
        assert time.monotonic() < deadline, f'the requests did not arrive:\n{old.output()}'
        assert all(p.poll() is None for p in waiting.values()), 'a client ended before the kill'
        client.executor.spin_once(timeout_sec=0.1)
    old.process.kill()  # SIGKILL: no goodbye on DDS
    assert old.process.wait(timeout=10) == -signal.SIGKILL
    planner.start()  # the same node again, at once, while the clients still wait
    # The clients notice once the killed node's DDS lease (20 s by default) has run out.
    for kind, proc in waiting.items():
        try:
            out, err = proc.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f'the {kind} client hung after the node was killed')
        assert proc.returncode == 3, (kind, proc.returncode, out, err)
        assert 'went away' in err and 'Traceback' not in err, err
    # The in-process request was lost with the node: no answer ever comes (the caller's
    # timeout is the only way out, as for any ROS service client).
    assert not in_process.done()
    assert not os.path.exists(f'/proc/{solver}'), 'the killed node left its solver running'
    client.wait_for_planner(planner.process)
    _plans(client)
    assert 'Traceback' not in planner.process.output()
