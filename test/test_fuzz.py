"""Property-based and fuzz tests: bad input ends in a clear error or a valid plan, never in an
uncaught exception, a hang or a dead node.

- the expression parser (random text, random well-formed trees, an injection corpus that must
  be refused without running anything and with bounded memory);
- the system-definition parser and the problem file (random mappings, random YAML-ish text,
  the aghf-plan CLI on random files);
- the node: random PlanMotion requests and goals (random lengths, NaN/inf, huge and tiny
  numbers, random unicode and expression text in system_definition) sent to ONE planner node
  process for the whole module.
"""
import contextlib
import copy
import io
import math
import os
import sys
import tempfile
import time
import tracemalloc
import warnings
from datetime import timedelta
from pathlib import Path

import pytest
import sympy
import yaml
from action_msgs.msg import GoalStatus
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from planner_harness import parking_request, planner_fixtures

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner import cli
from aghf_planner.errors import ProblemError, SystemDefinitionError, UnsafeExpressionError
from aghf_planner.expressions import ALLOWED_FUNCTIONS, parse_expression
from aghf_planner.problem import PROBLEM_KEYS, Limits, load_problem
from aghf_planner.systems import BUILTIN_SYSTEMS, SYSTEM_KEYS, get_system, system_from_mapping
from msg_adapters import (
    MAX_MESSAGE_CHARS,
    ErrorCode,
    RequestDefaults,
    error_code_for,
    job_from_request,
    one_line,
)

# AGHF_FUZZ_SCALE=10 runs ten times the examples (a deeper search, not for every run).
SCALE = float(os.environ.get('AGHF_FUZZ_SCALE', '1'))
PURE = settings(max_examples=int(300 * SCALE), deadline=timedelta(seconds=5), database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])
NODE = settings(PURE, max_examples=int(60 * SCALE), deadline=timedelta(seconds=60))

SYMBOLS = {name: sympy.Symbol(name, real=True) for name in ('x', 'y', 'theta')}
NON_FINITE = (sympy.I, sympy.zoo, sympy.oo, -sympy.oo, sympy.nan)
WILD_NUMBERS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 1e-300, 0.0, -0.0,
                2.0**53 + 1, 1e16]
# Expression text: plain, unusual, hostile and huge, mixed with random text below.
EXPRESSIONS = [
    'x', 'y', 'sin(x)', 'cos(y)', 'x*y', '1', '0', 'x**2', 'exp(x)', 'y**5', '1/x', 'log(x)',
    'sqrt(x)', 'tan(x)', 'x/y', 'atanh(x)', 'exp(x**2)*y', '1e308*x', 'x**(10**30)',
    '__import__("os")', '().__class__', 'lambda: 0', 'x.real', "'{0.__class__}'.format(x)",
    '(' * 60 + 'x' + ')' * 60, '+'.join(['x'] * 400), '9**9**9', 'ü', 'x\u202e', 'ｘ', '',
    'sin(sin(sin(sin(sin(x)))))', 'max(x, y, 1, 2, 3)', 'x' * 3000,
]
TOKENS = [
    'x', 'y', 'theta', 'pi', 'E', '1', '0', '2.5', '1e308', '1e-308', '10**30', '__class__',
    'foo', '(', ')', '*', '**', '/', '+', '-', ',', '.', '[', ']', 'lambda', 'import', ' ',
    '\n', '@', '%', '//', '<', '==', 'and', 'not', 'if', 'else', ':', '=', ':=', '...', "'a'",
    'f"{x}"', '0x10', '1_000', '1j', 'nan', 'inf', 'oo', 'I', 'Ｘ', 'ℯ', 'x̄', 'é', '\\', '\0',
    *sorted(ALLOWED_FUNCTIONS),
]


def _one_line_message(exc, prefix=''):
    """The message of a core error: one line that starts with the field, bounded."""
    text = str(exc)
    assert text.strip(), f'{type(exc).__name__} without a message'
    assert text.startswith(prefix), text
    assert '\n' not in text and len(text) <= MAX_MESSAGE_CHARS, text[:200]
    return text


# --- the expression parser -----------------------------------------------------------------------
token_soup = st.lists(st.sampled_from(TOKENS), max_size=40).map(''.join)


@PURE
@given(st.one_of(st.text(max_size=200), token_soup, st.sampled_from(EXPRESSIONS)))
def test_expression_text_parses_to_a_finite_real_expression_or_is_refused(text):
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', SyntaxWarning)  # ast.parse's, for '1if' and the like
        try:
            expr = parse_expression(text, SYMBOLS, where='drift[0]')
        except UnsafeExpressionError as exc:
            message = _one_line_message(exc, 'drift[0]: ')
            assert '\n' not in message and len(message) < 500, message
            return
    assert isinstance(expr, sympy.Expr)
    assert not expr.has(*NON_FINITE), (text, expr)
    assert expr.free_symbols <= set(SYMBOLS.values()), (text, expr)


def _leaf():
    return st.one_of(
        st.sampled_from(['x', 'y', 'theta', 'pi', 'E', '0', '1', '-1', '0.5', '1e308', '1e-320']),
        st.integers(-10**31, 10**31).map(str),
        st.floats(allow_nan=False, allow_infinity=False).map(repr),
    )


def _call(children):
    def apply(name_args):
        name, args = name_args
        return f'{name}({", ".join(args)})'
    arity = {name: (a, a) if isinstance(a, int) else a
             for name, (_, a) in ALLOWED_FUNCTIONS.items()}
    return st.sampled_from(sorted(arity)).flatmap(
        lambda name: st.lists(children, min_size=arity[name][0], max_size=arity[name][1])
        .map(lambda args: (name, args))).map(apply)


trees = st.recursive(
    _leaf(),
    lambda children: st.one_of(
        st.tuples(children, st.sampled_from(['+', '-', '*', '/', '**']), children)
        .map(lambda t: f'({t[0]}){t[1]}({t[2]})'),
        _call(children),
        children.map(lambda c: f'-({c})'),
    ),
    max_leaves=25,
)


@PURE
@given(trees)
def test_well_formed_expressions_build_finite_real_sympy_or_say_why_not(text):
    try:
        expr = parse_expression(text, SYMBOLS)
    except UnsafeExpressionError as exc:
        _one_line_message(exc, 'expression: ')
        return
    assert isinstance(expr, sympy.Expr) and not expr.has(*NON_FINITE), (text, expr)


MARKER = Path(tempfile.gettempdir()) / 'aghf_fuzz_pwned'
INJECTIONS = [
    f"__import__('os').system('touch {MARKER}')",
    "__builtins__.__import__('os')", '__builtins__', "__ｉｍｐｏｒｔ__('os')",
    '().__class__.__bases__[0].__subclasses__()', 'x.__class__.__mro__[1].__subclasses__()',
    'x.__class__', 'x.__dict__', 'sin.__globals__', 'sin.__call__(x)', 'x.evalf()',
    'x.subs(x, 1)', 'x.real', '(lambda: 0)()', 'lambda x: x', "eval('1')",
    "exec('import os')", "compile('1', '', 'eval')", "open('/etc/passwd').read()",
    "getattr(x, '__class__')", 'globals()', 'locals()', 'vars()', 'dir()', 'breakpoint()',
    "sympify('__import__(\"os\")')", "S('x')", "Symbol('x')", 'sympy.sympify("1")',
    'numpy.exp(1)', 'math.pi', "os.system('ls')", 'import os', 'from os import system',
    '[c for c in ().__class__.__base__.__subclasses__()]', '{}.keys()', '{1: 2}', '{1}',
    '[1, 2]', '(1, 2)', "'{0.__class__}'.format(x)", "f'{x.__class__}'", "b'abc'", "'abc'",
    '...', 'None', 'True', 'x if x else y', '(y := 1)', 'x[0]', 'x[0:1]', '*x', '**x',
    'sin(*x)', 'sin(x=1)', 'sin(**{"x": 1})', 'await x', 'yield x', 'x; 1', 'x\n1',
    "x\n__import__('os')", '\\x41', 'x\0', 'x @ y', 'x ^ y', 'x % y', 'x // y', 'x << 1',
    '~x', 'not x', 'x and y', 'x or y', 'x < y', 'x == y', 'x is y', 'x in y',
    '(' * 10_000 + ')' * 10_000, '(' * 200 + 'x' + ')' * 201, '-' * 1000 + 'x',
    '[' * 5000 + ']' * 5000, 'x' + '+x' * 5000, 'x' + '+x' * 600, '9**9**9**9', '10**10**10',
    '2**1000000', '(x+1)**(9**9**9)', 'sin(sin(sin(sin(sin(x)))))', 'exp(exp(exp(exp(exp(x)))))',
    '1' * 5000, '1' * 40, '1e' + '9' * 400, "'a' * 10**9", '[0] * 10**9', 'x' * 3000,
    'sqrt(-1)', '1/0', 'log(0)', 'I', 'oo', 'zoo', 'nan', '1j', 'acos(2)',
]
# Odd but harmless: parsed, to what they mean.
HARMLESS = {'(' * 200 + 'x' + ')' * 200: 'x', '(x+1)**100000': '(x + 1)**100000',
            'ｅｘｐ(x)': 'exp(x)', '1_000*x': '1000*x', '0x10': '16'}
# What running untrusted code would show (sys.addaudithook): nothing of it may happen.
FORBIDDEN_EVENTS = ('exec', 'os.system', 'subprocess.Popen', 'os.posix_spawn', 'os.exec',
                    'os.fork', 'ctypes.dlopen', 'socket.connect', 'os.remove', 'open', 'import')
_audit = {'on': False, 'events': []}


def _audit_hook(event, args):
    if _audit['on'] and event in FORBIDDEN_EVENTS:
        _audit['events'].append((event, repr(args)[:100]))


def test_the_injection_corpus_is_refused_without_running_anything_in_bounded_memory():
    sys.addaudithook(_audit_hook)  # it cannot be removed; it records only while 'on'
    for name, (_, arity) in ALLOWED_FUNCTIONS.items():  # sympy's lazy imports, done up front
        args = ', '.join(['x'] * (arity if isinstance(arity, int) else arity[0]))
        parse_expression(f'{name}({args}) + x**2/3 - pi*E', SYMBOLS)
    MARKER.unlink(missing_ok=True)
    tracemalloc.start()
    _audit['on'] = True
    slowest = 0.0
    try:
        for text in INJECTIONS:
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', SyntaxWarning)
                try:
                    accepted = parse_expression(text, SYMBOLS, where='drift[0]')
                except UnsafeExpressionError as exc:
                    message = _one_line_message(exc, 'drift[0]: ')
                    assert '\n' not in message and len(message) < 500, message
                else:
                    pytest.fail(f'{text[:60]!r} was accepted as {str(accepted)[:60]}')
            slowest = max(slowest, time.perf_counter() - t0)
        for text, meaning in HARMLESS.items():
            assert str(parse_expression(text, SYMBOLS)) == meaning
    finally:
        _audit['on'] = False
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert _audit['events'] == []
    assert not MARKER.exists()
    assert peak < 50 * 2**20, f'peak {peak / 2**20:.1f} MiB'
    assert slowest < 5.0, f'one attempt took {slowest:.1f} s'  # a bound on hangs


def test_an_injection_in_a_system_definition_is_an_invalid_system():
    for text in INJECTIONS[:20]:
        definition = {'states': ['x', 'y'], 'controls': ['u'], 'drift': [text, 0],
                      'inputs': [[0], [1]]}
        with pytest.raises(UnsafeExpressionError, match=r'^system\.drift\[0\]: '):
            system_from_mapping(definition)
    assert not MARKER.exists()


# --- the system-definition parser and the problem file -------------------------------------------
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**40, 10**40), st.floats(), st.text(max_size=20),
    st.sampled_from(['x', 'y', 'v', 'u', 'theta', '0', '1', 'sin(x)', 'x*y', 'unicycle',
                     '__import__("os")', *EXPRESSIONS[:12]]),
)
keys = st.one_of(st.sampled_from(sorted(PROBLEM_KEYS | SYSTEM_KEYS | {'penalty', 'grid_points',
                                                                      's_max', 'times'})),
                 st.text(max_size=8), st.integers(), st.booleans(), st.none())
values = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=5),
                                                   st.dictionaries(keys, c, max_size=5)),
                      max_leaves=30)
names = st.lists(st.sampled_from(['x', 'y', 'z', 'v', 'w', 'theta', 'u', 'a', 'pi', 'sin', '__x',
                                  'class', 'x y', '1x', 'é', 'ｘ']), max_size=4)
expression_or_value = st.one_of(st.sampled_from(EXPRESSIONS), scalars)
system_mappings = st.fixed_dictionaries(
    {'states': st.one_of(names, values), 'controls': st.one_of(names, values)},
    optional={
        'drift': st.one_of(st.lists(expression_or_value, max_size=4), values),
        'inputs': st.one_of(st.lists(st.lists(expression_or_value, max_size=3), max_size=4),
                            values),
        'complement': values, 'pose': values, 'name': scalars,
        'parameters': st.one_of(st.dictionaries(st.text(max_size=5), scalars, max_size=3),
                                values),
    },
)


@PURE
@given(st.one_of(system_mappings, values))
def test_a_random_system_mapping_is_a_system_or_a_system_definition_error(mapping):
    try:
        system = system_from_mapping(mapping)
    except SystemDefinitionError as exc:
        _one_line_message(exc, 'system')
        return
    except ProblemError as exc:  # UnknownSystemError: a mapping naming no built-in
        _one_line_message(exc, 'system: unknown system')
        return
    assert 1 <= system.m < system.n
    assert len(system.drift) == system.n and len(system.inputs) == system.n


def test_the_system_parser_names_bad_input_on_one_bounded_line():
    with pytest.raises(SystemDefinitionError) as info:
        system_from_mapping({'states': ['x', 'y'], 'controls': ['u'], 'drift': [0, 0],
                             'inputs': [[0], [1]], 'bad\nkey': 1})
    assert '\n' not in str(info.value)
    with pytest.raises(ProblemError) as info:
        get_system(['x'] * 100_000)
    assert len(str(info.value)) < 1000, f'{len(str(info.value))} characters'


problem_mappings = st.fixed_dictionaries(
    {}, optional={**{key: values for key in PROBLEM_KEYS},
                  'system': st.one_of(st.sampled_from(sorted(BUILTIN_SYSTEMS)),
                                      system_mappings, values)})


@PURE
@given(st.one_of(problem_mappings, values))
def test_a_random_problem_mapping_is_a_problem_or_a_problem_error(mapping):
    try:
        problem = load_problem(mapping) if isinstance(mapping, dict) else load_problem(
            {'system': mapping})
    except ProblemError as exc:
        _one_line_message(exc)
        return
    assert len(problem.start) == len(problem.goal) == problem.system.n
    assert all(math.isfinite(v) for v in (*problem.start, *problem.goal))
    assert problem.terminal_time > 0


def _mutated_yaml(data):
    """YAML text of a random mapping, maybe cut or spliced with random text."""
    return st.tuples(st.integers(0, 2), st.integers(0, 10_000), st.text(max_size=20)).map(
        lambda t: _mutate(yaml.safe_dump(data, allow_unicode=True), *t))


def _mutate(text, how, at, insert):
    at = at % (len(text) + 1)
    if how == 1:
        return text[:at]
    if how == 2:
        return text[:at] + insert + text[at:]
    return text


problem_texts = st.one_of(
    st.text(max_size=300),
    problem_mappings.flatmap(_mutated_yaml),
    st.sampled_from(['{', '[', ': :', '!!python/object/apply:os.system ["ls"]', '&a [*a]',
                     'a: &x [*x, *x]', '- ' * 50, '\ufeffsystem: unicycle', '%YAML 9.9\n---',
                     'system: !!binary aGVsbG8=', '? [a]\n: 1', '{' * 5000]),
)


@PURE
@given(problem_texts)
def test_random_problem_file_text_is_a_problem_or_a_problem_error(text):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / 'problem.yaml'
        path.write_text(text, encoding='utf-8', errors='surrogatepass')
        try:
            load_problem(path)
        except ProblemError as exc:
            _one_line_message(exc)


@settings(PURE, max_examples=int(100 * SCALE))
@given(st.one_of(problem_texts, st.binary(max_size=100).map(lambda b: b'\xff' + b)))
def test_the_cli_on_a_random_file_exits_with_its_code_and_no_traceback(text):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / 'problem.yaml'
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text, encoding='utf-8', errors='surrogatepass')
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                pytest.raises(SystemExit) as done:
            cli.main([str(path), '--timeout', '2', '--quiet'])
    code, err = done.value.code, err.getvalue()
    assert code in (0, 1, 2), (code, err)
    assert 'Traceback' not in err
    if code == 2:
        assert err.startswith('aghf-plan: error: '), err
    elif code == 1:
        assert err.startswith('status: '), err


# --- the node: random requests to one planner process --------------------------------------------
BUILTIN_STATES = {'unicycle': 3, 'double_integrator': 2, 'kinematic_car': 4,
                  'dynamic_unicycle': 5}
NODE_LIMITS = {'max_grid_points': 60, 'default_grid_points': 30, 'max_state_dimension': 8,
               'planning_timeout': 2.0, 'max_timeout': 3.0, 'max_definition_length': 4000}


planner, client = planner_fixtures('fuzz', record=True, busy_policy='reject',
                                   feedback_period=0.05, **NODE_LIMITS)


def wild_number():
    return st.one_of(st.floats(-3, 3), st.sampled_from(WILD_NUMBERS), st.floats())


def vector(n):
    good = st.lists(st.floats(-2, 2), min_size=n, max_size=n)
    return st.one_of(good, good, good, st.lists(wild_number(), min_size=n, max_size=n),
                     st.lists(st.floats(-2, 2), max_size=8))


def mask(n):
    return st.one_of(st.just([]), st.lists(st.booleans(), min_size=n, max_size=n),
                     st.lists(st.booleans(), max_size=7))


@st.composite
def definitions(draw):
    """system_definition text: a two-state system of random expressions, cut or random text."""
    expression = st.one_of(st.sampled_from(EXPRESSIONS), st.text(max_size=12),
                           st.integers(-3, 3), st.floats())
    rows = st.lists(st.lists(expression, min_size=1, max_size=1), min_size=2, max_size=2)
    system = {'states': ['x', 'y'], 'controls': ['u'],
              'drift': draw(st.lists(expression, min_size=2, max_size=2)),
              'inputs': draw(st.one_of(st.just([[0], [1]]), rows))}
    if draw(st.booleans()):
        system['complement'] = draw(rows)
    text = yaml.safe_dump(system, allow_unicode=True)
    cut = draw(st.integers(0, len(text)))
    return draw(st.sampled_from([text, text, text[:cut], draw(st.text(max_size=60)),
                                 text + ' ' * 5000]))


@st.composite
def plan_requests(draw, kind):
    if draw(st.integers(0, 3)) == 0:
        system, definition, n = draw(st.sampled_from(['', 'unicycle'])), draw(definitions()), 2
    else:
        system = draw(st.one_of(st.sampled_from(sorted(BUILTIN_STATES)),
                                st.text(max_size=12)))
        definition, n = '', BUILTIN_STATES.get(system, 3)
    return kind(
        system=system, system_definition=definition,
        start=draw(vector(n)), goal=draw(vector(n)),
        start_free=draw(mask(n)), goal_free=draw(mask(n)),
        free_terminal_time=draw(st.booleans()),
        terminal_time=draw(st.one_of(st.floats(0.2, 4), st.floats(0.2, 4), wild_number())),
        initial_scale=draw(st.one_of(st.just([]), st.just([]),
                                     st.lists(st.floats(0.5, 2), min_size=2, max_size=2),
                                     st.lists(wild_number(), max_size=3))),
        penalty=draw(st.one_of(st.just(0.0), st.floats(1, 1e5), wild_number())),
        grid_points=draw(st.one_of(st.just(0), st.integers(3, 60), st.integers(0, 2**32 - 1))),
        s_max=draw(st.one_of(st.just(0.0), st.floats(1e-3, 10), wild_number())),
        timeout=draw(st.one_of(st.just(0.0), st.floats(0.01, 3), wild_number())),
        frame_id=draw(st.one_of(st.just(''), st.text(max_size=20))),
    )


FIELD_VALUES = {
    'start': lambda n: vector(n), 'goal': lambda n: vector(n),
    'start_free': mask, 'goal_free': mask,
    'terminal_time': lambda n: wild_number(), 'penalty': lambda n: wild_number(),
    's_max': lambda n: wild_number(), 'timeout': lambda n: wild_number(),
    'initial_scale': lambda n: st.lists(wild_number(), max_size=3),
    'grid_points': lambda n: st.integers(0, 2**32 - 1),
    'free_terminal_time': lambda n: st.booleans(),
    'frame_id': lambda n: st.text(max_size=30),
    'system': lambda n: st.text(max_size=30),
    'system_definition': lambda n: definitions(),
}


@st.composite
def one_field_off(draw, kind):
    """A request that plans (parking or the double integrator, 30 points) with one field
    changed to a random value: each field's validation, and plans next to it."""
    request = draw(st.sampled_from(['parking', 'double_integrator']))
    if request == 'parking':
        request = parking_request(kind, grid_points=30)
    else:
        request = kind(system='double_integrator', start=[0.0, 0.0], goal=[1.0, 0.0],
                       terminal_time=1.0, grid_points=30)
    field = draw(st.sampled_from(sorted(FIELD_VALUES)))
    setattr(request, field, draw(FIELD_VALUES[field](len(request.start))))
    return request


ANSWERED_WITHIN = 30.0  # seconds: planning_timeout 2 s, max_timeout 3 s, plus the kill grace
# The node's validation, reproduced in this process from NODE_LIMITS: the oracle of the codes.
NODE_DEFAULTS = RequestDefaults(grid_points=NODE_LIMITS['default_grid_points'],
                                timeout=NODE_LIMITS['planning_timeout'])
NODE_CORE_LIMITS = Limits(max_grid_points=NODE_LIMITS['max_grid_points'],
                          max_dimension=NODE_LIMITS['max_state_dimension'],
                          max_definition_length=NODE_LIMITS['max_definition_length'],
                          max_timeout=NODE_LIMITS['max_timeout'])
# What a request that passes validation may end in.
PLAN_OUTCOMES = {ErrorCode.NONE, ErrorCode.NOT_CONVERGED, ErrorCode.SOLVER_FAILED,
                 ErrorCode.TIMEOUT, ErrorCode.INVALID_SYSTEM}  # (a singular F-bar on the way)
_seen_codes = []
# Core bugs found by this fuzz and not yet fixed: none. (The math range and domain errors of an
# integrated path leaving the drift's domain are DIVERGED now; test_faults.py tests them.)
KNOWN_INTERNAL_ERRORS: set[str] = set()
KNOWN_TRACEBACK_ENDS: set[str] = set()


def _unknown_tracebacks(log):
    """The last lines of the tracebacks in ``log`` that are not the known core bugs."""
    ends = []
    for block in log.split('Traceback (most recent call last):')[1:]:
        lines = [line for line in block.splitlines() if line and not line.startswith(' ')]
        end = lines[0] if lines else '?'
        if end not in KNOWN_TRACEBACK_ENDS:
            ends.append(end)
    return ends


def _as_sent(request):
    """The request as the node receives it: rosidl strings are C strings, cut at a NUL (the
    fuzz found it: system '\\x00' arrives as '')."""
    sent = copy.deepcopy(request)
    for name, kind in sent.get_fields_and_field_types().items():
        if kind == 'string':
            setattr(sent, name, getattr(sent, name).split('\0', 1)[0])
    return sent


def _expected(request):
    """The code and message the node must answer for an invalid request; None if valid."""
    try:
        job_from_request(_as_sent(request), NODE_DEFAULTS, NODE_CORE_LIMITS)
    except ProblemError as exc:
        return error_code_for(exc), one_line(str(exc))
    return None


def _check_answer(answer, expected):
    code = ErrorCode(answer.error_code)  # a defined code, or ValueError
    _seen_codes.append(code)
    assert code != ErrorCode.BUSY, 'one client at a time: never busy'
    assert '\n' not in answer.error_msg and len(answer.error_msg) <= MAX_MESSAGE_CHARS
    if expected is not None:  # refused by validation: the very code and message
        assert (code, answer.error_msg) == expected
    else:
        assert code in PLAN_OUTCOMES, (code, answer.error_msg)
        if 'internal error' in answer.error_msg:  # a bug, not bad input
            assert answer.error_msg in KNOWN_INTERNAL_ERRORS, answer.error_msg
    if code in (ErrorCode.NONE, ErrorCode.NOT_CONVERGED):
        points = len(answer.controls.points)
        assert points >= 2 and len(answer.path.poses) >= points
        assert math.isfinite(answer.terminal_time) and answer.terminal_time > 0
        assert math.isfinite(answer.energy) and math.isfinite(answer.endpoint_error)
        if code == ErrorCode.NOT_CONVERGED:
            assert answer.error_msg
    else:
        assert answer.error_msg, f'{code.name} without a message'
        assert len(answer.path.poses) == 0 and math.isnan(answer.terminal_time)


@NODE
@given(st.one_of(plan_requests(PlanMotionService.Request),
                 one_field_off(PlanMotionService.Request),
                 st.one_of(plan_requests(PlanMotionAction.Goal),
                           one_field_off(PlanMotionAction.Goal)).map(lambda g: ('goal', g))))
def test_random_requests_get_a_definite_answer_and_the_node_stays_up(client, planner, request):
    if isinstance(request, tuple):
        goal = request[1]
        handle = client.send_goal(goal, timeout=ANSWERED_WITHIN)
        assert handle.accepted, 'one client at a time: a goal is always accepted'
        outcome = client.result(handle.get_result_async(), timeout=ANSWERED_WITHIN)
        _check_answer(outcome.result, _expected(goal))
        succeeded = outcome.result.error_code == ErrorCode.NONE
        assert (outcome.status == GoalStatus.STATUS_SUCCEEDED) == succeeded
    else:
        _check_answer(client.call(request, timeout=ANSWERED_WITHIN), _expected(request))
    assert planner.alive(), planner.output()


def test_input_echoed_in_a_message_comes_back_on_one_bounded_line(client):
    unknown_key = yaml.safe_dump({'states': ['x', 'y'], 'controls': ['u'], 'drift': [0, 0],
                                  'inputs': [[0], [1]], 'bad\nkey': 1})
    cases = {'system_definition': (unknown_key, ErrorCode.INVALID_SYSTEM),
             'system': ('warp\ndrive ' * 20, ErrorCode.UNKNOWN_SYSTEM),  # under max_name_length
             'frame_id': ('\n' * 10, ErrorCode.NONE)}
    for field, (value, code) in cases.items():
        request = parking_request(grid_points=30)
        setattr(request, field, value)
        answer = client.call(request, timeout=ANSWERED_WITHIN)
        assert answer.error_code == code, answer.error_msg
        assert '\n' not in answer.error_msg and len(answer.error_msg) <= MAX_MESSAGE_CHARS


def test_after_the_fuzz_the_node_plans_and_logged_no_trace(client, planner):
    answer = client.call(parking_request(grid_points=30), timeout=ANSWERED_WITHIN)
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    assert planner.alive()
    assert _unknown_tracebacks(planner.output()) == []
    print('answers:', {c.name: _seen_codes.count(c) for c in sorted(set(_seen_codes))})
    if _seen_codes:  # the mix reached more than one kind of answer
        assert len(set(_seen_codes)) >= 3, sorted(set(_seen_codes))
