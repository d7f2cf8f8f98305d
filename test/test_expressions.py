"""The whitelist expression parser.

Valid text gives the sympy expression a hand-built reference (or the math module) says it should;
everything else (code injection, oversized or pathological input, non-finite or complex values) is
rejected quickly with a one-line UnsafeExpressionError that names the offending construct.
"""

import ast
import builtins
import math
import re
import time

import numpy as np
import pytest
import sympy

from aghf_planner.errors import SystemDefinitionError, UnsafeExpressionError
from aghf_planner.expressions import (
    ALLOWED_FUNCTIONS,
    MAX_CALL_DEPTH,
    RESERVED_NAMES,
    check_names,
    parse_expression,
)

try:
    import hypothesis
    from hypothesis import strategies as st
except ImportError:  # pragma: no cover - hypothesis is a test extra
    hypothesis = None

x, y, theta = sympy.symbols('x y theta', real=True)
SYMBOLS = {'x': x, 'y': y, 'theta': theta}
PARAMETERS = {'k': 2.5, 'n': 3, 'g': 9.81}
WHERE = "expression 'drift[1]'"
NON_FINITE = (sympy.zoo, sympy.oo, -sympy.oo, sympy.nan)


def parse(text, **kwargs):
    kwargs.setdefault('parameters', PARAMETERS)
    return parse_expression(text, SYMBOLS, **kwargs)


def rejection(text, **kwargs):
    """Parse text that must be rejected; return the message, checking its form and speed."""
    start = time.perf_counter()
    with pytest.raises(UnsafeExpressionError) as info:
        parse(text, where=WHERE, **kwargs)
    elapsed = time.perf_counter() - start
    message = str(info.value)
    assert elapsed < 1.0, f'rejection took {elapsed:.2f} s'
    assert message.startswith(f'{WHERE}: ')
    assert '\n' not in message and len(message) < 400
    return message


def value_at(expr, point):
    """Evaluate a parsed expression at {symbol: float} with the math module."""
    return sympy.lambdify(list(point), expr, modules='math')(*point.values())


# Valid expressions --------------------------------------------------------------------------

@pytest.mark.parametrize(
    ('text', 'reference'),
    [
        ('cos(theta)', sympy.cos(theta)),
        ('-x**2 + 3*y/2', -x**2 + sympy.Rational(3, 2) * y),
        ('atan2(y, x)', sympy.atan2(y, x)),
        ('pi', sympy.pi),
        ('E', sympy.E),
        ('2*pi*x', 2 * sympy.pi * x),
        ('k*x', sympy.Float(2.5) * x),
        ('n*x**n', 3 * x**3),
        ('-g*sin(theta)', -sympy.Float(9.81) * sympy.sin(theta)),
        ('sqrt(x**2 + y**2)', sympy.sqrt(x**2 + y**2)),
        ('exp(-x)*cos(theta)', sympy.exp(-x) * sympy.cos(theta)),
        ('log(x)', sympy.log(x)),
        ('tan(theta) + tanh(x) + sinh(y) - cosh(theta)',
         sympy.tan(theta) + sympy.tanh(x) + sympy.sinh(y) - sympy.cosh(theta)),
        ('asin(x) + acos(y) + atan(theta)', sympy.asin(x) + sympy.acos(y) + sympy.atan(theta)),
        ('asinh(x) + acosh(y) + atanh(theta)',
         sympy.asinh(x) + sympy.acosh(y) + sympy.atanh(theta)),
        ('abs(x) + abs(y)', sympy.Abs(x) + sympy.Abs(y)),
        ('min(x, 1) + max(y, theta, -1)', sympy.Min(x, 1) + sympy.Max(y, theta, -1)),
        ('(x + y)*(x - y)', (x + y) * (x - y)),
        ('x - x', sympy.Integer(0)),
        ('+x', x),
        ('2**-3', sympy.Rational(1, 8)),
        ('sin(pi/6)', sympy.Rational(1, 2)),
        ('3', sympy.Integer(3)),
        ('-3', sympy.Integer(-3)),
        ('1.5', sympy.Float(1.5)),
        ('1e-3*x', sympy.Float(0.001) * x),
        ('0x10 + 1_000', sympy.Integer(1016)),
        ('  x + 1  ', x + 1),
        ('(x +\n y)', x + y),
        ('cos(theta)  # heading rate', sympy.cos(theta)),
        ('sin(sin(sin(sin(x))))', sympy.sin(sympy.sin(sympy.sin(sympy.sin(x))))),
    ],
)
def test_valid_expression_equals_hand_built_reference(text, reference):
    result = parse(text)
    assert isinstance(result, sympy.Expr)
    assert result == reference


@pytest.mark.parametrize(
    ('text', 'reference'),
    [
        ('sin(x)', lambda x, y: math.sin(x)),
        ('cos(x)', lambda x, y: math.cos(x)),
        ('tan(x)', lambda x, y: math.tan(x)),
        ('asin(x)', lambda x, y: math.asin(x)),
        ('acos(x)', lambda x, y: math.acos(x)),
        ('atan(y)', lambda x, y: math.atan(y)),
        ('atan2(y, x)', lambda x, y: math.atan2(y, x)),
        ('atan2(y, -x)', lambda x, y: math.atan2(y, -x)),
        ('sinh(y)', lambda x, y: math.sinh(y)),
        ('cosh(y)', lambda x, y: math.cosh(y)),
        ('tanh(y)', lambda x, y: math.tanh(y)),
        ('asinh(y)', lambda x, y: math.asinh(y)),
        ('acosh(1 - y)', lambda x, y: math.acosh(1 - y)),
        ('atanh(x)', lambda x, y: math.atanh(x)),
        ('exp(y)', lambda x, y: math.exp(y)),
        ('log(x)', lambda x, y: math.log(x)),
        ('log(x, 3)', lambda x, y: math.log(x, 3)),
        ('log(8, 2) * x', lambda x, y: 3 * x),
        ('sqrt(x)', lambda x, y: math.sqrt(x)),
        ('abs(y)', lambda x, y: abs(y)),
        ('min(x, y)', lambda x, y: min(x, y)),
        ('max(x, y, 0.5, -x)', lambda x, y: max(x, y, 0.5, -x)),
        ('sin(1) * x', lambda x, y: math.sin(1) * x),
        ('exp(-40)', lambda x, y: math.exp(-40)),
    ],
)
def test_whitelisted_function_matches_math_module(text, reference):
    point = {x: 0.3, y: -1.7}
    assert value_at(parse(text), point) == pytest.approx(reference(0.3, -1.7), rel=1e-12)


def test_every_whitelisted_function_is_covered_by_a_math_reference():
    covered = {'sin', 'cos', 'tan', 'asin', 'acos', 'atan', 'atan2', 'sinh', 'cosh', 'tanh',
               'asinh', 'acosh', 'atanh', 'exp', 'log', 'sqrt', 'abs', 'min', 'max'}
    assert set(ALLOWED_FUNCTIONS) == covered


@pytest.mark.parametrize('text', ['sin(1)', 'log(2)', 'exp(2)', 'atan2(1, 3)', 'max(pi, 3)'])
def test_functions_of_constants_fold_to_floats(text):
    result = parse(text)
    assert isinstance(result, sympy.Float)
    assert float(result) == pytest.approx(
        {'sin(1)': math.sin(1), 'log(2)': math.log(2), 'exp(2)': math.exp(2),
         'atan2(1, 3)': math.atan2(1, 3), 'max(pi, 3)': math.pi}[text], rel=1e-14)


def test_parameters_are_substituted_by_their_values():
    result = parse('k*x + n - g', parameters={'k': 2.5, 'n': 3, 'g': 1})
    assert result == sympy.Float(2.5) * x + 2
    assert result.free_symbols == {x}


@pytest.mark.parametrize(
    ('value', 'reference'),
    [(3, sympy.Integer(3)), (-2, sympy.Integer(-2)), (2.5, sympy.Float(2.5)),
     (np.float64(0.25), sympy.Float(0.25)), (np.int64(7), sympy.Integer(7))],
)
def test_plain_number_is_converted_directly(value, reference):
    result = parse(value)
    assert result == reference and type(result) is type(reference)


def test_symbols_without_real_assumption_come_back_as_the_same_objects_and_fast():
    # Built with real stand-ins: the same text with plain symbols takes seconds in sympy's
    # assumption system ("is cosh(3*u**3 + v) real?") if built directly.
    u, v = sympy.symbols('u v')
    text = ' + '.join(f'1/({i + 1} - cosh({i + 2}*u**3 + v))' for i in range(20))
    start = time.perf_counter()
    result = parse_expression(text, {'u': u, 'v': v})
    assert time.perf_counter() - start < 2.0
    assert result.free_symbols == {u, v}
    reference = sum(1 / (i + 1 - math.cosh((i + 2) * 0.3**3 - 0.2)) for i in range(20))
    assert value_at(result, {u: 0.3, v: -0.2}) == pytest.approx(reference, rel=1e-12)


@pytest.mark.parametrize(
    ('text', 'reference'),
    [('k / (abs(abs(theta)))**-1', lambda t: 2.5 * abs(t)),
     ('x / (1/tanh(tanh(theta)))', lambda t: 0.3 * math.tanh(math.tanh(t))),
     ('x * ((sin(cos(theta)))**2)**-1', lambda t: 0.3 / math.sin(math.cos(t)) ** 2),
     ('((sqrt(exp(sin(theta))))**2)**3', lambda t: math.exp(math.sin(t)) ** 3)],
)
def test_nested_powers_of_functions_evaluate_correctly_when_compiled(text, reference):
    # Powers of nested calls are built unevaluated (see test above); sympy's code printer
    # mis-prints some unevaluated shapes (c/(1/b) as c/1/b), so compile and compare.
    assert value_at(parse(text), {x: 0.3, theta: -0.8}) == pytest.approx(reference(-0.8))


def test_result_is_finite_real_and_only_in_declared_symbols():
    result = parse('sqrt(x**2)*exp(y) - atan2(y, x)/k')
    assert result.free_symbols <= set(SYMBOLS.values())
    assert not result.has(*NON_FINITE, sympy.I)
    assert value_at(result, {x: -2.0, y: 0.5}) == pytest.approx(
        2.0 * math.exp(0.5) - math.atan2(0.5, -2.0) / 2.5)


# Rejections ---------------------------------------------------------------------------------

INJECTIONS = [
    ("__import__('os').system('touch /tmp/pwned')", "'.system'"),
    ('().__class__.__bases__[0].__subclasses__()', "'.__subclasses__'"),
    ('lambda: 1', 'lambda'),
    ('[x for x in ()]', 'list comprehension'),
    ("eval('1')", "'eval'"),
    ("exec('1')", "'exec'"),
    ("open('/etc/passwd')", "'open'"),
    ('x.real', "'.real'"),
    ("f'{x}'", 'f-string'),
    ("'%s' % x", "'%'"),
    ('x if y else 1', 'conditional expression'),
    ('x < y', "'<'"),
    ('(x := 1)', ':='),
    ("getattr(x, 'y')", "'getattr'"),
    ('globals()', "'globals'"),
    ('sin(x, y=1)', "'y=1'"),
    ('sin(*x)', "'*x'"),
    ('sin(**x)', "'**x'"),
    ('unknown_name', "'unknown_name'"),
    ('x ^ 2', "'^'"),
    ('__import__', "'__import__'"),
    ('__builtins__', "'__builtins__'"),
    ("__import__('os')", "'__import__'"),
    ('sympy.sin(x)', "'.sin'"),
    ('x.__class__.__mro__', "'.__mro__'"),
    ('(lambda: 1)()', 'lambda'),
    ("compile('1', '', 'eval')", "'compile'"),
    ('breakpoint()', "'breakpoint'"),
    ('vars()', "'vars'"),
    ('type(x)', "'type'"),
    ('x[0]', 'subscript'),
    ('{x: 1}', 'dict display'),
    ('{x}', 'set display'),
    ('[x, y]', 'list display'),
    ('(x, y)', 'tuple'),
    ('[*x]', 'list display'),
    ('x and y', "'and'"),
    ('x or y', "'or'"),
    ('not x', "'not'"),
    ('~x', "'~'"),
    ('x @ y', "'@'"),
    ('x // y', "'//'"),
    ('x % y', "'%'"),
    ('x << 1', "'<<'"),
    ('x | y', "'|'"),
    ('x == y', "'=='"),
    ('x in y', "'in'"),
    ('await x', 'await'),
    ('(yield)', 'yield'),
    ("'text'", 'string literal'),
    ("b'x'", 'bytes literal'),
    ('1j', 'complex literal'),
    ('True', "'True'"),
    ('None', "'None'"),
    ('...', "'Ellipsis'"),
    ('sin', "'sin'"),
    ('x(1)', "'x'"),
    ('sin(x)(1)', "'sin(x)'"),
    ('atan2(x)', "'atan2'"),
    ('sin(x, y)', "'sin'"),
    ('max(x)', "'max'"),
    ('sin(sin(sin(sin(sin(x)))))', 'nested more than'),
    ('1' * 31, 'more than 30 digits'),
    ('x +', 'syntax error at column'),
    ('sin(x', 'syntax error at column'),
    ('x\n+ 1', 'syntax error at line 2'),
    ('x\\\n+ 1', 'backslash'),
]


@pytest.mark.parametrize(('text', 'token'), INJECTIONS)
def test_injection_and_disallowed_construct_is_rejected_naming_the_token(text, token):
    assert token in rejection(text)


@pytest.mark.parametrize(
    ('text', 'token'),
    [
        ('1/0', "'1/0'"),
        ('x/0', "'x/0'"),
        ('1/(x - x)', "'1/(x - x)'"),
        ('log(0)', "'log(0)'"),
        ('log(x, 1)', "'log(x, 1)'"),
        ('atan2(0, 0)', "'atan2(0, 0)'"),
        ('0**-1', "'0**-1'"),
        ('exp(1000)', "'exp(1000)'"),
        ('1e308*10', "'1e308*10'"),
        ('1e999', "'1e999'"),
    ],
)
def test_non_finite_value_is_rejected(text, token):
    message = rejection(text)
    assert token in message
    assert 'finite' in message or 'too large' in message


@pytest.mark.parametrize(
    'text',
    ['sqrt(-1)', 'asin(2)', 'acosh(0)', '(-8)**(1/3)', 'log(-1)', '(-2)**0.5', '(1-pi)**0.5'],
)
def test_complex_value_is_rejected(text):
    message = rejection(text)
    assert repr(text) in message and 'not real' in message


@pytest.mark.parametrize(
    ('text', 'token'),
    [('9**9**9**9', "'9**9**9'"), ('10**300', "'10**300'"), ('(3*x)**700', "'(3*x)**700'"),
     ('2**1000', "'2**1000'"), ('999999999999999999999999999999**9', 'exact constant')],
)
def test_exponent_blow_up_is_rejected_before_it_is_computed(text, token):
    message = rejection(text)
    assert token in message
    assert 'too large' in message or 'exact constant' in message


@pytest.mark.parametrize(
    ('text', 'token'),
    [
        ('x' * 10**5, '100000 characters long'),
        ('(' * 10000 + 'x' + ')' * 10000, '20001 characters long'),
        ('-' * 100000 + 'x', '100001 characters long'),
        ('+'.join(['x'] * 5000), '9999 characters long'),
        ('x\0', 'NUL byte'),
        ('x + \ud800', 'cannot be parsed'),
        ('', 'empty'),
        ('   \n ', 'empty'),
    ],
)
def test_oversized_or_empty_text_is_rejected_before_parsing(text, token):
    assert token in rejection(text)


@pytest.mark.parametrize(
    'text',
    ['(' * 10000 + 'x' + ')' * 10000, '-' * 100000 + 'x', '+'.join(['x'] * 5000),
     '+'.join(['x'] * 50000), '[' * 5000, 'sin(' * 3000 + 'x' + ')' * 3000],
)
def test_pathological_nesting_is_rejected_quickly_even_without_a_length_limit(text):
    message = rejection(text, max_length=10**6)
    assert 'nested' in message or 'syntax error' in message or 'syntax nodes' in message


@pytest.mark.parametrize(
    'value', [True, False, None, [1], {'a': 1}, b'x', object(), 1 + 2j, float('nan'),
              float('inf'), -float('inf'), 10**40],
)
def test_non_string_non_number_or_non_finite_value_is_rejected(value):
    with pytest.raises(UnsafeExpressionError) as info:
        parse(value, where=WHERE)
    assert str(info.value).startswith(f'{WHERE}: ') and '\n' not in str(info.value)


def test_malicious_expression_creates_no_file(tmp_path):
    target = tmp_path / 'pwned'
    payloads = [
        f"__import__('os').system('touch {target}')",
        f"open('{target}', 'w')",
        f"__import__('pathlib').Path('{target}').touch()",
        f"exec(\"open('{target}', 'w')\")",
        f"eval(\"__import__('os').system('touch {target}')\")",
        f"[c for c in ().__class__.__base__.__subclasses__() if c.__name__ == 'Popen'][0]"
        f"(['touch', '{target}'])",
        f"(lambda: __import__('os').system('touch {target}'))()",
        f"sin(x).__class__.__init__.__globals__['__builtins__']['open']('{target}', 'w')",
    ]
    for payload in payloads:
        with pytest.raises(UnsafeExpressionError):
            parse(payload)
        assert not target.exists(), payload


def test_parsing_never_evaluates_text(monkeypatch):
    texts = ['cos(theta) - k*x**2/2', 'atan2(y, x) + max(x, 1)', 'sqrt(1 + exp(-x))']
    for text in texts:
        parse(text)  # warm up sympy's lazy imports before the builtins are replaced
    real_compile = builtins.compile

    def only_to_ast(source, filename, mode, flags=0, *args, **kwargs):
        assert flags & ast.PyCF_ONLY_AST, f'{source!r} compiled to code'
        return real_compile(source, filename, mode, flags, *args, **kwargs)

    def forbidden(*args, **kwargs):
        raise AssertionError(f'called with {args!r}')

    monkeypatch.setattr(builtins, 'compile', only_to_ast)
    for name in ('eval', 'exec'):
        monkeypatch.setattr(builtins, name, forbidden)
    for name in ('sympify', 'parse_expr'):
        monkeypatch.setattr(sympy, name, forbidden)
    for text in texts:
        assert isinstance(parse(text), sympy.Expr)
    for text, _ in INJECTIONS[:20]:
        with pytest.raises(UnsafeExpressionError):
            parse(text)


# Limits and arguments -----------------------------------------------------------------------

def balanced_sum(leaves):
    terms = ['x'] * leaves
    while len(terms) > 1:
        pairs = [f'({a} + {b})' for a, b in zip(terms[::2], terms[1::2])]
        terms = pairs + terms[len(pairs) * 2:]
    return terms[0]


def test_node_limit_rejects_a_wide_shallow_expression():
    text = balanced_sum(300)
    assert 'more than 500 syntax nodes' in rejection(text)
    assert parse(text, max_nodes=1000) == 300 * x


def test_depth_limit_rejects_deep_nesting_and_can_be_raised():
    text = '-' * 60 + 'x'
    assert 'nested more than 50 levels' in rejection(text)
    assert parse(text, max_depth=100) == x


def test_length_limit_can_be_raised():
    text = 'x' + ' ' * 2500
    assert '2501 characters long, over the limit of 2000' in rejection(text)
    assert parse(text, max_length=3000) == x


def test_call_nesting_limit_counts_calls_not_parentheses():
    assert MAX_CALL_DEPTH == 4
    assert parse('((((((sin(x))))))) + sin(cos(tan(exp(x))))') is not None
    assert 'nested more than 4 calls deep' in rejection('sin(cos(tan(exp(log(x)))))')


def test_integer_literal_digit_limit():
    assert parse('9' * 30) == sympy.Integer(10**30 - 1)
    assert 'more than 30 digits' in rejection('9' * 31)


@pytest.mark.parametrize('limit', ['max_length', 'max_nodes', 'max_depth'])
@pytest.mark.parametrize('bad', [0, -1, 1.5, True, None])
def test_invalid_limit_argument_is_a_value_error(limit, bad):
    with pytest.raises(ValueError, match=limit):
        parse('x', **{limit: bad})


def test_non_symbol_in_symbols_is_a_type_error():
    with pytest.raises(TypeError, match="'x'"):
        parse_expression('x', {'x': 'x'})


def test_where_label_is_kept_on_one_line():
    with pytest.raises(UnsafeExpressionError) as info:
        parse('1/0', where='system\n  drift[0]')
    assert str(info.value).startswith('system drift[0]: ')


# Names and parameters -----------------------------------------------------------------------

@pytest.mark.parametrize('names', [['x', 'y', 'theta'], ['theta_1', '_x', 'θ', 'v2', 'match'], []])
def test_check_names_accepts_valid_names(names):
    check_names(names, 'system')


@pytest.mark.parametrize(
    ('names', 'token'),
    [
        (['1x'], "'1x' is not a valid identifier"),
        (['a b'], "'a b' is not a valid identifier"),
        ([''], "'' is not a valid identifier"),
        (['x-y'], "'x-y'"),
        (['lambda'], "'lambda' is a Python keyword"),
        (['None'], "'None' is a Python keyword"),
        (['__x'], "'__x' is not allowed"),
        (['__import__'], "'__import__' is not allowed"),
        (['sin'], "'sin' is reserved"),
        (['atan2'], "'atan2' is reserved"),
        (['pi'], "'pi' is reserved"),
        (['E'], "'E' is reserved"),
        (['I'], "'I' is reserved"),
        (['numpy'], "'numpy' is reserved"),
        (['x', 'y', 'x'], "'x' is declared more than once"),
        ([3], "'3' is not a string"),
        (['ﬁ'], 'NFKC'),
    ],
)
def test_check_names_rejects_invalid_duplicate_reserved_or_dunder_names(names, token):
    with pytest.raises(SystemDefinitionError) as info:
        check_names(names, 'system')
    message = str(info.value)
    assert message.startswith('system: ') and token in message and '\n' not in message


def test_reserved_names_cover_functions_and_constants():
    assert set(ALLOWED_FUNCTIONS) | {'pi', 'E'} <= RESERVED_NAMES


@pytest.mark.parametrize(
    ('parameters', 'token'),
    [({'x': 1.0}, "'x' is declared more than once"), ({'sin': 1.0}, "'sin' is reserved"),
     ({'k': True}, "parameter 'k'"), ({'k': float('nan')}, "parameter 'k'"),
     ({'k': 'a'}, "parameter 'k'"), ({'k': None}, "parameter 'k'"),
     ({'k': 10**40}, "parameter 'k'")],
)
def test_invalid_parameter_is_a_system_definition_error(parameters, token):
    with pytest.raises(SystemDefinitionError) as info:
        parse('x', parameters=parameters, where=WHERE)
    assert token in str(info.value)


# Properties ---------------------------------------------------------------------------------

TOKENS = [
    'x', 'y', 'theta', 'k', 'pi', 'E', 'q', '_x', '__import__', '__class__', 'os', 'eval',
    'sin', 'cos', 'atan2', 'sqrt', 'log', 'max', 'exp', 'lambda', 'if', 'else', 'for', 'in',
    'not', 'and', 'or', 'None', 'True', '0', '1', '2', '0.5', '1e308', '1e999', '10', '9',
    '99999999999999999999999999999999', '0x1f', '1j', "'s'", '"s"', "f'{x}'", '+', '-', '*',
    '/', '**', '^', '%', '//', '@', '<', '==', ':=', '=', '.', ',', ':', '(', ')', '[', ']',
    '{', '}', ' ', '\n', '#', '\\', '\0', '...', '*x', '**x',
]


def check_outcome(text):
    """The parse property: a finite, real sympy.Expr in the declared names, or a rejection."""
    try:
        result = parse(text, where=WHERE)
    except UnsafeExpressionError as exc:
        message = str(exc)
        assert message.startswith(f'{WHERE}: ') and '\n' not in message
        return
    assert isinstance(result, sympy.Expr)
    assert result.free_symbols <= set(SYMBOLS.values())
    assert not result.has(*NON_FINITE, sympy.I)


if hypothesis is not None:
    import datetime

    PROPERTY_SETTINGS = hypothesis.settings(
        max_examples=300, deadline=datetime.timedelta(seconds=2),
        suppress_health_check=[hypothesis.HealthCheck.too_slow],
    )

    @pytest.mark.filterwarnings('ignore::SyntaxWarning', 'ignore::DeprecationWarning')
    @PROPERTY_SETTINGS
    @hypothesis.given(st.text(max_size=300))
    def test_random_text_parses_to_a_finite_expression_or_is_rejected(text):
        check_outcome(text)

    @pytest.mark.filterwarnings('ignore::SyntaxWarning', 'ignore::DeprecationWarning')
    @PROPERTY_SETTINGS
    @hypothesis.given(st.lists(st.sampled_from(TOKENS), max_size=40).map(''.join))
    def test_random_token_soup_parses_to_a_finite_expression_or_is_rejected(text):
        check_outcome(text)

    POINT = {'x': 0.7, 'y': -1.3, 'theta': 0.4, 'k': 2.5, 'pi': math.pi}
    UNARY = {
        'sin': math.sin, 'cos': math.cos, 'atan': math.atan, 'tanh': math.tanh,
        'exp': math.exp, 'sqrt': math.sqrt, 'abs': abs, 'log': math.log, 'sinh': math.sinh,
        'asinh': math.asinh,
    }
    BINARY = {'atan2': math.atan2, 'min': min, 'max': max}

    def leaves():
        names = st.sampled_from(sorted(POINT)).map(lambda n: (n, lambda p, n=n: p[n]))
        numbers = st.sampled_from(['1', '2', '3', '0.5', '2.5']).map(
            lambda t: (t, lambda p, t=t: float(t)))
        return names | numbers

    def combine(children):
        # Each reference value gets + 0.0, which turns IEEE's -0.0 into the 0 sympy computes
        # exactly (atan2(-0.0, -1) is -pi, atan2(0, -1) is pi).
        def unary(name, child):
            text, f = child
            return f'{name}({text})', lambda p: UNARY[name](f(p)) + 0.0

        def binary(name, a, b):
            return f'{name}({a[0]}, {b[0]})', lambda p: BINARY[name](a[1](p), b[1](p)) + 0.0

        def operator(op, a, b):
            functions = {'+': lambda u, v: u + v, '-': lambda u, v: u - v,
                         '*': lambda u, v: u * v, '/': lambda u, v: u / v}
            return f'({a[0]}) {op} ({b[0]})', lambda p: functions[op](a[1](p), b[1](p)) + 0.0

        def power(a, exponent):
            return f'({a[0]})**{exponent}', lambda p: a[1](p) ** exponent + 0.0

        return (
            st.builds(unary, st.sampled_from(sorted(UNARY)), children)
            | st.builds(binary, st.sampled_from(sorted(BINARY)), children, children)
            | st.builds(operator, st.sampled_from('+-*/'), children, children)
            | st.builds(power, children, st.sampled_from([2, 3, -1]))
            | children.map(lambda c: (f'-({c[0]})', lambda p: -c[1](p) + 0.0))
        )

    def reference(f, point):
        try:
            value = f(point)
        except (ValueError, ZeroDivisionError, OverflowError):
            return None
        return value if isinstance(value, float) and math.isfinite(value) else None

    @PROPERTY_SETTINGS
    @hypothesis.given(st.recursive(leaves(), combine, max_leaves=12))
    def test_random_whitelisted_expression_matches_the_math_module(case):
        text, f = case
        hypothesis.assume(text.count('(') < 60)
        value = reference(f, POINT)
        nudged = reference(f, {name: v * (1 + 1e-9) for name, v in POINT.items()})
        hypothesis.assume(value is not None and nudged is not None and abs(value) < 1e8)
        # Skip ill-conditioned cases, where rounding alone changes the value.
        hypothesis.assume(abs(nudged - value) <= 1e-6 * (1 + abs(value)))
        try:
            result = parse(text)
        except UnsafeExpressionError as exc:
            # Only the limits may refuse an expression the math module evaluates (call nesting;
            # exact constants, as powers of 1/3 soon pass 256 bits while staying small), and an
            # exact singularity: of a constant, where rounding hides it (log(sin(pi)), sin(pi)
            # being 1.2e-16 in floating point), or atan2(0, 0), which math calls 0.
            message = str(exc)
            segment = re.search(r"'([^']*)' at column", message)
            constant = segment is not None and not re.search(r'\b(x|y|theta)\b', segment[1])
            undefined_angle = "'atan2(" in message and 'evaluates to nan' in message
            assert ('calls deep' in message or 'exact constant' in message or constant
                    or undefined_angle), message
            return
        point = {symbol: POINT[name] for name, symbol in SYMBOLS.items()}
        try:
            got = value_at(result, point)
        except (ValueError, ZeroDivisionError, OverflowError):
            pytest.fail(f'{text!r} parsed to {result} which fails to evaluate at {POINT}')
        assert got == pytest.approx(value, rel=1e-7, abs=1e-7), (text, result)
