"""Bounds on input, checked before anything is expanded, echoed or allocated: the YAML loader
(YAML 1.2 floats, alias expansion, number length), the echo helper, the solver settings' table
and the request fields."""
import dataclasses
import datetime
import time

import pytest

from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner import EXAMPLES, load_problem
from aghf_planner.errors import LimitExceededError, ProblemError, shown, shown_list
from aghf_planner.problem import Limits, parse_yaml
from aghf_planner.settings import SETTING_BOUNDS, SolverSettings
from aghf_planner.systems import MAX_DIMENSION
from aghf_planner.yaml_text import MAX_EXPANDED_NODES
from msg_adapters import ErrorCode, error_code_for, job_from_request, request_from_mapping


@pytest.mark.parametrize('text, value', [
    ('1e4', 1e4), ('1e-3', 1e-3), ('2E+1', 20.0), ('-2.5e-1', -0.25), ('.5', 0.5), ('1.', 1.0),
    ('1.0e+4', 1e4), ('1_000.5', 1000.5), ('10', 10), ('-7', -7), ('0x10', 16), ('1_000', 1000),
    ('.inf', float('inf')), ('yes', True), ('null', None), ('1e', '1e'), ('e4', 'e4'),
    ('1e4x', '1e4x'), ('2001-12-14', datetime.date(2001, 12, 14)), ('"1e4"', '1e4'),
])
def test_scalars_resolve_as_yaml_1_2_floats_and_1_1_otherwise(text, value):
    parsed = parse_yaml(f'v: {text}')['v']
    assert parsed == value and type(parsed) is type(value)


def test_the_readmes_penalty_1e4_is_a_number():
    problem = load_problem(parse_yaml('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\n'
                                      'terminal_time: 2\nsolver: {penalty: 1e4}\n'))
    assert problem.solver.penalty == 1e4


def test_a_few_aliases_are_fine_and_an_expansion_over_the_bound_is_refused():
    assert parse_yaml('a: &x [1, 2]\nb: *x\n') == {'a': [1, 2], 'b': [1, 2]}
    levels = ['l0: &l0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]']
    levels += [f'l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 10) + ']' for i in range(1, 6)]
    assert 10**6 > MAX_EXPANDED_NODES
    t0 = time.monotonic()
    with pytest.raises(ProblemError, match='aliases followed'):
        parse_yaml('\n'.join(levels))
    assert time.monotonic() - t0 < 5


@pytest.mark.parametrize('text, match', [
    ('v: ' + '9' * 401, 'characters'), ('a: &a [*a]', 'recursive'), ('[' * 100_000, 'YAML'),
    ('\x84', 'invalid YAML'),
])
def test_unbounded_yaml_is_one_line(text, match):
    with pytest.raises(ProblemError, match=match) as info:
        parse_yaml(text)
    assert '\n' not in str(info.value) and len(str(info.value)) < 300


def _dag(depth):
    """A list that refers to itself 2**depth times over: small in memory, huge to repr."""
    node = ['x' * 1000]
    for _ in range(depth):
        node = [node, node]
    return node


@pytest.mark.parametrize('make', [lambda: _dag(60), lambda: 'y' * 10**7, lambda: 10**5000,
                                  lambda: {i: i for i in range(10**5)}, lambda: 'a\nb\rc'],
                         ids=['dag', 'long string', 'huge int', 'big dict', 'newlines'])
def test_shown_is_bounded_before_formatting(make):
    value = make()
    t0 = time.monotonic()
    text = shown(value)
    assert time.monotonic() - t0 < 0.5
    assert len(text) <= 40 and '\n' not in text and '\r' not in text


def test_shown_list_looks_at_a_bounded_number_of_values():
    text = shown_list(str(i) * 1000 for i in range(10**5))
    assert len(text) < 400


def test_every_solver_setting_has_a_bound():
    assert set(SETTING_BOUNDS) == {f.name for f in dataclasses.fields(SolverSettings)}
    defaults = SolverSettings()
    for name, bound in SETTING_BOUNDS.items():  # every default lies within its own bound
        value = getattr(defaults, name)
        if isinstance(value, str):
            assert value in bound.choices
        elif not isinstance(value, bool):
            assert bound.low <= value <= bound.high, name


def test_the_settings_mapping_is_dataclasses_asdict_and_holds_only_scalars():
    # as_dict copies nothing: right only while every setting is a scalar
    settings = SolverSettings(grid_points=40, form='preconditioned')
    assert settings.as_dict() == dataclasses.asdict(settings)
    assert all(type(v) in (bool, int, float, str) for v in settings.as_dict().values())


@pytest.mark.parametrize('name', [n for n, b in SETTING_BOUNDS.items()
                                  if not b.choices and b.high])
def test_every_numeric_setting_over_its_bound_is_refused_naming_it(name):
    bound = SETTING_BOUNDS[name]
    whole = isinstance(getattr(SolverSettings(), name), int)
    over = int(bound.high) + 1 if whole else bound.high * 2
    with pytest.raises(LimitExceededError, match=f'solver.{name}'):
        load_problem({**EXAMPLES['parallel_parking'], 'solver': {name: over}})
    with pytest.raises(ProblemError, match=f'solver.{name}'):
        load_problem({**EXAMPLES['parallel_parking'], 'solver': {name: [1]}})


def _request(**fields):
    request = request_from_mapping(EXAMPLES['parallel_parking'], PlanMotionService.Request)
    for name, value in fields.items():
        setattr(request, name, value)
    return request


@pytest.mark.parametrize('field, value', [
    ('frame_id', 'f' * 257), ('system', 's' * 257), ('start', [0.0] * 1025),
    ('goal_free', [False] * 1025), ('initial_scale', [1.0] * 1025),
])
def test_every_request_field_over_its_bound_is_refused_first(field, value):
    request = _request(**{field: value}, system_definition='{states: [__import__]}')
    with pytest.raises(LimitExceededError, match=field):
        job_from_request(request)


def test_a_request_reads_numbers_as_people_write_them():
    text = ('{states: [p, v], controls: [u], parameters: {k: 2E+1, c: 1e-3}, drift: [v, 0], '
            'inputs: [[0], ["k*c"]]}')
    request = _request(system_definition=text, start=[0.0, 0.0], goal=[1.0, 0.0],
                       free_terminal_time=False, initial_scale=[])
    job = job_from_request(request)
    assert job.problem.system.inputs[1][0] == pytest.approx(0.02)


@pytest.mark.parametrize('change, where', [
    ({'name': 'n' * 257}, 'name'), ({'system': 'u' * 257}, 'system.name'),
    ({'system': {'name': 'u' * 257}}, 'system.name'),
])
def test_names_in_a_problem_are_bounded(change, where):
    with pytest.raises(LimitExceededError, match=f'^{where}: 257 characters'):
        load_problem({**EXAMPLES['parallel_parking'], **change})


def test_the_integrated_paths_steps_are_bounded():
    load_problem({**EXAMPLES['parallel_parking'], 'solver': {'grid_points': 5000, 'substeps': 10}})
    with pytest.raises(LimitExceededError, match='solver.substeps: 11 substeps on up to 5000'):
        load_problem({**EXAMPLES['parallel_parking'],
                      'solver': {'grid_points': 5000, 'substeps': 11}})


@pytest.mark.parametrize('change, where', [
    ({'terminal_time': 10**400}, 'terminal_time'), ({'start': [0, 10**400, 0]}, r'start\[1\]'),
    ({'solver': {'grid_points': 10**400}}, 'solver.grid_points'),
    ({'solver': {'penalty': -(10**400)}}, 'solver.penalty'),
    ({'initial_scale': [1, 2**70]}, None),
])
def test_integers_of_any_size_are_numbers_or_one_line(change, where):
    mapping = {**EXAMPLES['parallel_parking'], **change}
    if where is None:  # 2**70 is a number like any other
        assert load_problem(mapping).initial_scale == (1.0, float(2**70))
        return
    with pytest.raises(ProblemError, match=f'^{where}: ') as info:
        load_problem(mapping)
    assert len(str(info.value)) < 200


UNSAFE = "__import__('os').system('true')"


def _chain(n):
    """An n-state chain of integrators whose drift is unsafe text: only a parse would see it."""
    states = [f'q{i}' for i in range(n)]
    return {'system': {'states': states, 'controls': ['u'], 'drift': [UNSAFE, *states[2:], 0],
                       'inputs': [[0]] * (n - 1) + [[1]]},
            'start': [0.0] * n, 'goal': [1.0] + [0.0] * (n - 1), 'terminal_time': 1.0}


@pytest.mark.parametrize('n, limits, limit', [
    (MAX_DIMENSION + 1, Limits(), MAX_DIMENSION),
    (MAX_DIMENSION + 1, Limits(max_dimension=MAX_DIMENSION + 100), MAX_DIMENSION),
    (5, Limits(max_dimension=4), 4),
])
def test_too_many_states_is_one_limit_with_one_code_before_any_parsing(n, limits, limit):
    with pytest.raises(LimitExceededError,
                       match=f'^system.states: {n} states is over the limit {limit}$') as info:
        load_problem(_chain(n), limits)
    assert error_code_for(info.value) == ErrorCode.INVALID_REQUEST


def test_a_built_in_system_over_the_dimension_limit_is_refused():
    with pytest.raises(LimitExceededError, match='^system.states: 3 states is over the limit 2$'):
        load_problem(EXAMPLES['parallel_parking'], Limits(max_dimension=2))


@pytest.mark.parametrize('solver, field', [({'grid_points': 301}, 'solver.grid_points'),
                                           ({'s_max': 11.0}, 'solver.s_max')])
def test_solver_limits_answer_before_the_system_is_parsed(solver, field):
    with pytest.raises(LimitExceededError, match=f'^{field}: '):
        load_problem({**_chain(3), 'solver': solver}, Limits(max_grid_points=300, max_s_max=10.0))
