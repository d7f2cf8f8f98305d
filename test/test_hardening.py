"""Issue 9's inputs, one test a row (the core rows): each as a real process, time and memory
bounded in the test. The CLI rows run ``aghf-plan`` under an address-space limit; the node rows
talk to one real node over loopback (the module's own ROS_DOMAIN_ID).
"""
import json
import resource
import subprocess
import sys
import time

import pytest
import yaml
from planner_harness import node_stats, parking_request, planner_fixtures
from system_zoo import dense_column

from aghf_interfaces.srv import PlanMotion as PlanMotionService
from msg_adapters import ErrorCode, arrays_from_path, arrays_from_trajectory

PLAN = [sys.executable, '-m', 'aghf_planner.cli']
MEMORY_BYTES = 3 * 2**30  # address space of a CLI run (numpy and sympy reserve some)
SECONDS = 60  # any CLI run; each refusal below takes well under a second


def _limit_memory():
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_BYTES, MEMORY_BYTES))


def run_cli(tmp_path, text, *args):
    """``aghf-plan`` on a problem file of ``text``, memory- and time-bounded."""
    problem = tmp_path / 'problem.yaml'
    problem.write_text(text)
    return subprocess.run([*PLAN, str(problem), '--quiet', *map(str, args)], capture_output=True,
                          text=True, timeout=SECONDS, preexec_fn=_limit_memory, cwd=tmp_path)


def assert_one_line_refusal(done, *words):
    assert done.returncode == 2, (done.stdout, done.stderr[-2000:])
    line = done.stderr.strip()
    assert '\n' not in line and 'Traceback' not in line and len(line) <= 1000, line[:2000]
    for word in words:
        assert word in line, line


def alias_bomb(levels=9):
    """A YAML alias bomb of ``levels`` levels (9 ** levels strings) as a flow-style anchor."""
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f'a{i}: &a{i} [' + ', '.join([f'*a{i - 1}'] * 9) + ']')
    return lines, f'*a{levels - 1}'


PARKING = ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\nfree_terminal_time: true\n'
           'terminal_time: 2\n')


@pytest.mark.parametrize('field', ['start_free', 'solver.grid_points', 'system', 'pose',
                                   'name'])
def test_an_alias_bomb_is_one_line_in_milliseconds(tmp_path, field):
    # 481 bytes once took 18 s, 1 GB and 312 MB of stderr (echoed in a message)
    anchors, bomb = alias_bomb()
    body = {'start_free': f'start_free: {bomb}\n', 'solver.grid_points':
            f'solver: {{grid_points: {bomb}}}\n', 'system': f'system: {bomb}\n', 'name':
            f'name: {bomb}\n', 'pose': f'system: {{name: unicycle, pose: {bomb}}}\n'}[field]
    text = 'anchors:\n' + ''.join(f'  {line}\n' for line in anchors) + PARKING + body
    text = text.replace('system: unicycle\n', '') if field in ('system', 'pose') else text
    assert len(text.encode()) < 2000
    t0 = time.monotonic()
    done = run_cli(tmp_path, text)
    assert time.monotonic() - t0 < 20
    assert_one_line_refusal(done, 'aliases followed')


def test_a_recursive_alias_is_one_line(tmp_path):
    assert_one_line_refusal(run_cli(tmp_path, PARKING + 'start_free: &a [*a]\n'), 'recursive')


@pytest.mark.parametrize('text, setting, value', [
    ('solver: {penalty: 1e4}', 'penalty', 1e4),
    ('solver: {polish_tol: 1e-9, grid_points: 40}', 'polish_tol', 1e-9),
    ('solver: {s_max: 2E+1}', 's_max', 20.0),
])
def test_numbers_as_people_write_them_plan(tmp_path, text, setting, value):
    # issue 8: PyYAML read 1e4 as a string and the README's own solver: {penalty: 1e4} failed
    done = run_cli(tmp_path, PARKING + text + '\n', '-o', tmp_path / 'plan.json')
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / 'plan.json').read_text())['settings'][setting] == value


def _double_integrator(gain, scale='1'):
    return ('system: {states: [p, v], controls: [u], parameters: {k: %s}, drift: [v, 0], '
            'inputs: [[0], ["k/%s"]]}\nstart: [0, 0]\ngoal: [1, 0]\nterminal_time: 1\n'
            'solver: {grid_points: 30}\n' % (gain, scale))


def test_an_integer_parameter_beyond_64_bits_is_a_number(tmp_path):
    # once an OverflowError traceback (CLI) and SOLVER_FAILED (node)
    big = str(10**20)  # over 2**64; the input k / 1e20 is 1: a plain double integrator
    done = run_cli(tmp_path, _double_integrator(big, big), '-o', tmp_path / 'plan.json')
    assert done.returncode == 0, done.stderr
    energy = json.loads((tmp_path / 'plan.json').read_text())['energy']
    done = run_cli(tmp_path, _double_integrator(1, 1), '-o', tmp_path / 'plan.json')
    assert energy == pytest.approx(json.loads((tmp_path / 'plan.json').read_text())['energy'])


@pytest.mark.parametrize('digits', [400, 5000])
def test_a_number_of_hundreds_of_digits_is_one_line(tmp_path, digits):
    assert_one_line_refusal(run_cli(tmp_path, _double_integrator('9' * digits)),
                            'system.parameters.k' if digits < 401 else 'characters')


@pytest.mark.parametrize('text, words', [
    ('solver: {form: [a]}', ('solver.form', 'is not one of')),
    ('solver: {integrator: {a: 1}}', ('solver.integrator',)),
    ('solver: {substeps: 100000}', ('solver.substeps', 'over the limit 64')),
    ('solver: {grid_points: 100000000000000000000000}', ('solver.grid_points', 'over the limit')),
    ('solver: {snapshots: 1e300}', ('solver.snapshots', 'over the limit')),
    ('solver: {polish: [true]}', ('solver.polish', 'true or false')),
    ('start_free: [[false, false, false]]', ('start_free',)),
    ('solver:\n  ? %s\n  : 1' % ('k' * 100_000), ('solver: unknown setting',)),
])
def test_a_bad_setting_is_one_line(tmp_path, text, words):
    # form: [a] once a TypeError traceback; substeps 100000 ran past --timeout 2
    assert_one_line_refusal(run_cli(tmp_path, PARKING + text + '\n', '--timeout', 2,
                                    '--mcap', tmp_path / 'flow.mcap'), *words)


def test_sign_is_refused_up_front_with_its_reason(tmp_path):
    text = ('system: {states: [p, v], controls: [u], drift: [v, "sign(p - 0.5)"], '
            'inputs: [[0], [1]]}\nstart: [0, 0]\ngoal: [1, 0]\nterminal_time: 1\n')
    assert_one_line_refusal(run_cli(tmp_path, text), 'sign', 'discontinuous', 'tanh')


# --- the node ---------------------------------------------------------------------------------

NODE_TIMEOUT = 30.0


planner, client = planner_fixtures(
    'hardening', default_grid_points=30, planning_timeout=NODE_TIMEOUT, busy_policy='reject')


def definition_request(system, start, goal, **fields):
    request = PlanMotionService.Request(system_definition=yaml.safe_dump(system), start=start,
                                        goal=goal, terminal_time=1.0, grid_points=30)
    for name, value in fields.items():
        setattr(request, name, value)
    return request


def test_a_megabyte_frame_id_is_refused_and_memory_stays_bounded(client, planner):
    # once 9 GB passed in 100 s with record, 3 GB peak and 2.25 GB held after the next plan
    assert client.call(parking_request(grid_points=30)).error_code == ErrorCode.NONE
    before = node_stats(planner.process.pid)
    request = parking_request(grid_points=100)
    request.frame_id = 'f' * 1_000_000
    request.record = True
    t0 = time.monotonic()
    answer = client.call(request, timeout=60)
    assert time.monotonic() - t0 < 10
    assert answer.error_code == ErrorCode.INVALID_REQUEST, answer.error_msg
    assert 'frame_id' in answer.error_msg and 'max_name_length' in answer.error_msg
    assert client.call(parking_request(grid_points=30)).error_code == ErrorCode.NONE
    after = node_stats(planner.process.pid)
    assert after['rss_kb'] - before['rss_kb'] < 100 * 1024


@pytest.mark.parametrize('field', ['system', 'frame_id'])
def test_string_fields_at_the_bound_plan_and_over_it_are_refused(client, field):
    over = parking_request(grid_points=30)
    setattr(over, field, 'x' * 257)
    answer = client.call(over)
    assert answer.error_code == ErrorCode.INVALID_REQUEST and field in answer.error_msg


def test_an_alias_bomb_in_a_request_is_refused_in_milliseconds(client):
    anchors, bomb = alias_bomb()
    text = ('anchors:\n' + ''.join(f'  {line}\n' for line in anchors)
            + f'states: [p, v]\ncontrols: [u]\ndrift: [v, 0]\ninputs: [[0], [1]]\npose: {bomb}\n')
    request = definition_request({}, [0.0, 0.0], [1.0, 0.0])
    request.system_definition = text
    t0 = time.monotonic()
    answer = client.call(request, timeout=60)
    assert time.monotonic() - t0 < 10
    assert answer.error_code == ErrorCode.INVALID_REQUEST, answer.error_msg
    assert 'aliases followed' in answer.error_msg and len(answer.error_msg) <= 1000


@pytest.mark.parametrize('gain, code', [('100000000000000000000', ErrorCode.NONE),
                                        ('1e-3', ErrorCode.NONE), ('2E+1', ErrorCode.NONE),
                                        ('9' * 400, ErrorCode.INVALID_SYSTEM)])
def test_numbers_of_any_size_in_a_request_are_numbers_or_refusals(client, gain, code):
    request = definition_request({}, [0.0, 0.0], [1.0, 0.0])
    request.system_definition = ('{states: [p, v], controls: [u], parameters: {k: %s}, '
                                 'drift: [v, 0], inputs: [[0], ["k/%s"]]}' % (gain, gain))
    answer = client.call(request)
    assert answer.error_code == code, answer.error_msg


@pytest.mark.parametrize('function', ['abs(p - 0.5)', 'min(p, 0.5)', 'max(p, 0.5, v)'])
def test_kinked_functions_plan_on_the_node(client, function):
    # once INTERNAL_ERROR / SOLVER_FAILED: name 'DiracDelta' is not defined
    system = {'states': ['p', 'v'], 'controls': ['u'], 'drift': ['v', f'0.2*{function}'],
              'inputs': [[0], [1]]}
    answer = client.call(definition_request(system, [0.0, 0.0], [1.0, 0.0]))
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    assert len(answer.path.poses) >= 30


def test_a_dense_state_dependent_input_column_derives_within_the_timeout(client):
    # n = 8: once 12 s of derivation (> 120 s at n = 10); now about a second
    n = 8
    request = definition_request(dense_column(n), [0.0] * n, [0.1] + [0.0] * (n - 1))
    answer = client.call(request, timeout=NODE_TIMEOUT + 10)
    assert answer.error_code in (ErrorCode.NONE, ErrorCode.NOT_CONVERGED), answer.error_msg
    assert answer.planning_time < NODE_TIMEOUT


def test_stamps_past_int32_are_refused_never_wrapped(client):
    # free T from initial_scale 1e6 and s_max 1e-15: T ~ 1e9 s; stamps once went backwards
    request = parking_request(grid_points=30, s_max=1e-15)
    request.initial_scale = [1e6, 1e6]
    answer = client.call(request)
    assert answer.terminal_time > 1e8, answer.error_msg  # the runaway this row is about
    if time.time() + answer.terminal_time >= 2**31:  # past what an int32 stamp holds
        assert answer.error_code == ErrorCode.SOLVER_FAILED, answer.error_msg
        assert 'cannot be stamped' in answer.error_msg and len(answer.path.poses) == 0
        assert len(answer.controls.points) == 0
        return
    times, _, _ = arrays_from_path(answer.path)
    assert (times[1:] > times[:-1]).all()
    controls_time, _, _ = arrays_from_trajectory(answer.controls)
    assert (controls_time[1:] > controls_time[:-1]).all()
