"""Names cannot change a plan: whatever a state, control or parameter is called (names drawn from
Python's, numpy's, math's and sympy's namespaces), the plan equals the plan with neutral names
(same status and T, E to 1e-9) or the name is refused up front; and every whitelisted function
plans end to end (abs, min and max included, whose derivatives are taken almost everywhere).
"""
import builtins
import math
import re
from pathlib import Path

import numpy as np
import pytest
import sympy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aghf_planner import load_problem
from aghf_planner.codegen import almost_everywhere, lambdify
from aghf_planner.errors import SystemDefinitionError, UnsafeExpressionError
from aghf_planner.expressions import ALLOWED_FUNCTIONS, REFUSED_FUNCTIONS
from aghf_planner.planner import plan
from aghf_planner.result import PlanStatus

# One use of each whitelisted function, in the states A and B, defined all along the motion
# (A from 0 to 1, B around 0); abs, min and max have their kink inside it.
USES = {
    'sin': 'sin(A)', 'cos': 'cos(A)', 'tan': 'tan(A/4)', 'asin': 'asin(tanh(A)/2)',
    'acos': 'acos(tanh(A)/2)', 'atan': 'atan(A)', 'atan2': 'atan2(A, 2)', 'sinh': 'sinh(A)',
    'cosh': 'cosh(A)', 'tanh': 'tanh(A)', 'asinh': 'asinh(A)', 'acosh': 'acosh(2 + A**2)',
    'atanh': 'atanh(tanh(A)/2)', 'exp': 'exp(A/2)', 'log': 'log(2 + A**2, 3) + log(2 + B**2)',
    'sqrt': 'sqrt(1 + A**2)', 'abs': 'abs(A - 1/2)', 'min': 'min(A, 1/2)',
    'max': 'max(A, 1/2, B)',
}
NEUTRAL = ('a', 'b', 'c', 'k')
# Names a user might pick that the generated code once confused with its own.
TRICKY = ['e', 'E', 'pi', 'arcsin', 'arctan2', 'arcsinh', 'sin', 'sign', 'abs', 'array',
          'numpy', 'math', 'select', 'amin', 'amax', 'heaviside', 'x0', 'x1', '_Dummy_1',
          'nan', 'inf', 'builtins', 'Symbol', 'Float', 'lambda_', 'print', 'exec', 'range']
NAMESPACE = sorted({name for module in (builtins, np, math, sympy) for name in dir(module)
                    if name.isidentifier()} | set(TRICKY))


def problem(names, use, **solver):
    """A small double-integrator-like problem using ``use`` (text in A, B, C, K) under
    ``names`` for the states A, B, the control C and the parameter K."""
    mapping = dict(zip('ABCK', names, strict=True))

    def text(template):
        return re.sub(r'\b[ABCK]\b', lambda m: mapping[m.group()], template)

    system = {'states': [mapping['A'], mapping['B']], 'controls': [mapping['C']],
              'parameters': {mapping['K']: 0.2},
              'drift': [text('B'), text(f'K*({use}) - E*K*B')],
              'inputs': [[0], [text('1 + K*cos(A)/2')]]}
    return load_problem({'system': system, 'start': [0, 0], 'goal': [1, 0], 'terminal_time': 1,
                         'solver': {'grid_points': 24, **solver}})


_REFERENCE: dict[str, object] = {}


def reference(function):
    """The plan with neutral names (planned once per function)."""
    if function not in _REFERENCE:
        _REFERENCE[function] = plan(problem(NEUTRAL, USES[function]))
    return _REFERENCE[function]


def assert_same_plan(result, expected):
    assert result.status == expected.status, result.message
    assert result.terminal_time == expected.terminal_time
    assert result.energy == pytest.approx(expected.energy, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(result.states, expected.states, rtol=1e-9, atol=1e-9)


def test_every_whitelisted_function_has_a_use():
    assert set(USES) == set(ALLOWED_FUNCTIONS)


@pytest.mark.parametrize('function', sorted(USES))
def test_every_whitelisted_function_plans_end_to_end(function):
    result = reference(function)
    assert result.status == PlanStatus.CONVERGED, result.message
    assert math.isfinite(result.energy) and result.endpoint_error < 0.05


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(function=st.sampled_from(sorted(USES)),
       names=st.lists(st.sampled_from(NAMESPACE), min_size=4, max_size=4))
def test_any_name_plans_like_a_neutral_name_or_is_refused(function, names):
    try:
        candidate = problem(names, USES[function])
    except SystemDefinitionError as exc:  # reserved, a keyword, declared twice, ...
        assert '\n' not in str(exc) and len(str(exc)) < 300
        return
    assert_same_plan(plan(candidate), reference(function))


@pytest.mark.parametrize('names', [('p', 'e', 'u', 'k'), ('arcsin', 'arctan2', 'arcsinh', 'e'),
                                   ('select', 'array', 'amin', 'heaviside'),
                                   ('x1', 'x0', '_Dummy_1', 'lambda_')])
@pytest.mark.parametrize('function', ['sin', 'abs', 'max', 'atan2'])
def test_names_the_generated_code_uses_plan_like_neutral_names(names, function):
    assert_same_plan(plan(problem(names, USES[function])), reference(function))


def test_the_constant_e_under_a_state_named_e_is_eulers_number():
    # drift [e, -E*p]: once read as the state e (E = 10.60 instead of 8.03)
    def energy(states):
        system = {'states': states, 'controls': ['u'],
                  'drift': [states[1], f'-E*{states[0]}'], 'inputs': [[0], [1]]}
        return plan(load_problem({'system': system, 'start': [0, 0], 'goal': [1, 0],
                                  'terminal_time': 1, 'solver': {'grid_points': 24}})).energy

    assert energy(['p', 'e']) == pytest.approx(energy(['p', 'q']), rel=1e-12)


def test_a_constant_gain_e_under_a_state_named_e_is_full_rank():
    # inputs [[0], [E]] under a state e: once "F not full rank" (E read as the state, 0 at start)
    system = {'states': ['p', 'e'], 'controls': ['u'], 'drift': ['e', 0], 'inputs': [[0], ['E']]}
    result = plan(load_problem({'system': system, 'start': [0, 0], 'goal': [1, 0],
                                'terminal_time': 1, 'solver': {'grid_points': 24}}))
    assert result.status == PlanStatus.CONVERGED, result.message
    assert result.energy == pytest.approx(12 / math.e**2, rel=2e-2)  # 12 / E^2, the optimum


@pytest.mark.parametrize('function', sorted(REFUSED_FUNCTIONS))
def test_a_refused_function_is_refused_up_front_with_its_reason(function):
    with pytest.raises(UnsafeExpressionError, match='discontinuous') as info:
        problem(NEUTRAL, f'{function}(A - 1/2)')
    assert 'tanh' in str(info.value) and '\n' not in str(info.value)


@pytest.mark.parametrize('expr, derivative', [
    (lambda x, y: sympy.Abs(x), lambda x, y: np.sign(x)),
    (lambda x, y: sympy.Max(x, y), lambda x, y: np.where(x > y, 1.0, np.where(x < y, 0.0, 0.5))),
    (lambda x, y: sympy.Min(x, y), lambda x, y: np.where(x < y, 1.0, np.where(x > y, 0.0, 0.5))),
])
def test_kinks_are_differentiated_almost_everywhere(expr, derivative):
    x, y = sympy.symbols('x y', real=True)
    first = lambdify([x, y], [almost_everywhere(sympy.diff(expr(x, y), x))])
    second = lambdify([x, y], [almost_everywhere(sympy.diff(expr(x, y), x, 2))])
    xs, ys = np.array([-1.0, 0.0, 0.3, 2.0]), np.array([0.0, 0.0, 1.0, 1.0])
    np.testing.assert_array_equal(np.broadcast_to(first(xs, ys)[0], xs.shape), derivative(xs, ys))
    np.testing.assert_array_equal(np.broadcast_to(second(xs, ys)[0], xs.shape), 0.0)


@pytest.mark.parametrize('names', [('x', 'y', 'theta', 'u'), ('e', 'select', 'arctan2', 'tau'),
                                   ('a', 'tau', 'x0', 'array')])
def test_free_terminal_time_plans_alike_under_any_names(names):
    # the free-time augmentation adds states of its own (tau, a) beside the user's
    def free_time(x, y, theta, u):
        system = {'states': [x, y, theta], 'controls': [u], 'drift': [f'cos({theta})',
                  f'sin({theta})', 0], 'inputs': [[0], [0], [1]]}
        return plan(load_problem({'system': system, 'start': [0, 0, 0], 'goal': [0, 1, 0],
                                  'free_terminal_time': True, 'terminal_time': 2,
                                  'solver': {'grid_points': 30}}))

    expected = free_time('p', 'q', 'r', 'w')
    assert expected.status == PlanStatus.CONVERGED, expected.message
    assert_same_plan(free_time(*names), expected)


def test_only_codegen_compiles_user_expressions():
    # every compiled function goes through codegen.lambdify, so no caller can forget renaming
    package = Path(__file__).resolve().parent.parent / 'aghf_planner'
    direct = re.compile(r'sympy\.lambdify\(|from sympy(\.utilities\.lambdify)? import .*lambdify')
    offenders = [f'{path.name}:{number}' for path in sorted(package.rglob('*.py'))
                 if path.name != 'codegen.py'
                 for number, line in enumerate(path.read_text().splitlines(), start=1)
                 if direct.search(line)]
    assert offenders == []
