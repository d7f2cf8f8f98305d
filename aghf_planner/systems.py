"""Affine control systems ``xdot = h(x) + F(x) u``: definitions, built-ins and the complement F_c.

A :class:`System` is identified by its definition as canonical JSON text (:attr:`System.source`);
its sympy expressions are parsed from that text by the whitelist parser of
:mod:`aghf_planner.expressions`. Built-in systems are written as the same mappings a user writes
in YAML, so every system goes through one code path. A definition is parsed (and so checked)
when it is loaded, unless this code version has parsed it before and said so in the model cache
(:mod:`aghf_planner.model_cache`): then sympy is not needed until a derivation needs it.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from . import model_cache
from .errors import (
    LimitExceededError,
    SystemDefinitionError,
    UnknownSystemError,
    finite_float,
    shown,
    shown_list,
)

if TYPE_CHECKING:  # sympy is imported only to parse or derive, never for a known system
    import sympy

SYSTEM_KEYS = frozenset(
    {'name', 'states', 'controls', 'parameters', 'drift', 'inputs', 'complement', 'pose'}
)
POSE_KEYS = ('x', 'y', 'z', 'yaw')
MAX_DIMENSION = 64
"""The most states a system may have; ``Limits.max_dimension`` (the node's parameter) may say
fewer, never more. Checked before any expression is parsed."""


@dataclass(frozen=True)
class System:
    """An affine control system with named states and controls.

    ``source`` is the definition (states, controls, parameters and the expression texts) as
    canonical JSON: the system's identity for the model caches. ``drift``, ``inputs`` and
    ``complement`` are its sympy expressions, parsed from it on first use.
    """

    name: str
    states: tuple[str, ...]
    controls: tuple[str, ...]
    source: str
    pose: tuple[tuple[str, str], ...] = ()

    @property
    def drift(self) -> tuple[sympy.Expr, ...]:
        """h(x), one expression per state."""
        return _expressions(self.source)[0]

    @property
    def inputs(self) -> tuple[tuple[sympy.Expr, ...], ...]:
        """F(x), n rows of m expressions."""
        return _expressions(self.source)[1]

    @property
    def complement(self) -> tuple[tuple[sympy.Expr, ...], ...] | None:
        """The definition's F_c (n rows of n - m expressions), or None."""
        return _expressions(self.source)[2]

    @property
    def has_complement(self) -> bool:
        """Whether the definition gives F_c (known without parsing)."""
        return _definition(self.source)['complement'] is not None

    @property
    def n(self) -> int:
        """State dimension."""
        return len(self.states)

    @property
    def m(self) -> int:
        """Control dimension."""
        return len(self.controls)

    @property
    def symbols(self) -> tuple[sympy.Symbol, ...]:
        """The state symbols, in order."""
        import sympy

        return tuple(sympy.Symbol(s, real=True) for s in self.states)

    def pose_map(self) -> dict[str, str]:
        """Which state stands for x, y, z and yaw (by name unless the definition says)."""
        if self.pose:
            return dict(self.pose)
        guess = {'x': 'x', 'y': 'y', 'z': 'z', 'yaw': 'theta'}
        found = {k: v for k, v in guess.items() if v in self.states}
        if 'yaw' not in found and 'yaw' in self.states:
            found['yaw'] = 'yaw'
        if 'x' not in found and 'p' in self.states:
            found['x'] = 'p'
        return found


BUILTIN_SYSTEMS: dict[str, dict[str, Any]] = {
    'unicycle': {
        'states': ['x', 'y', 'theta'],
        'controls': ['u'],
        'drift': ['cos(theta)', 'sin(theta)', 0],
        'inputs': [[0], [0], [1]],
    },
    'dynamic_unicycle': {
        'states': ['x', 'y', 'theta', 'v', 'omega'],
        'controls': ['accel', 'alpha'],
        'drift': ['v*cos(theta)', 'v*sin(theta)', 'omega', 0, 0],
        'inputs': [[0, 0], [0, 0], [0, 0], [1, 0], [0, 1]],
    },
    'double_integrator': {
        'states': ['p', 'v'],
        'controls': ['a'],
        'drift': ['v', 0],
        'inputs': [[0], [1]],
    },
    'kinematic_car': {
        'states': ['x', 'y', 'theta', 'phi'],
        'controls': ['phi_rate'],
        'parameters': {'wheelbase': 1.0},
        'drift': ['cos(theta)', 'sin(theta)', 'tan(phi)/wheelbase', 0],
        'inputs': [[0], [0], [0], [1]],
    },
}


def _names(value: Any, key: str, where: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence) or not value:
        raise SystemDefinitionError(f'{where}.{key}: expected a non-empty list of names')
    if not all(isinstance(v, str) for v in value):
        raise SystemDefinitionError(f'{where}.{key}: every entry must be a string name')
    return tuple(value)


def _matrix(value: Any, rows: int, cols: int, key: str, where: str) -> list[list[Any]]:
    """Check an n x k nested list; a flat list of n entries is accepted when k is 1."""
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != rows:
        raise SystemDefinitionError(f'{where}.{key}: expected {rows} rows of {cols} expressions')
    out = []
    for i, row in enumerate(value):
        if cols == 1 and (isinstance(row, (str, int, float)) and not isinstance(row, bool)):
            row = [row]
        if isinstance(row, str) or not isinstance(row, Sequence) or len(row) != cols:
            raise SystemDefinitionError(
                f'{where}.{key}[{i}]: expected a row of {cols} expressions'
            )
        out.append(list(row))
    return out


def system_from_mapping(definition: Mapping[str, Any], where: str = 'system',
                        max_dimension: int = MAX_DIMENSION) -> System:
    """Build a :class:`System` from a YAML-style mapping, parsing expressions safely; more
    than ``max_dimension`` states (or :data:`MAX_DIMENSION`) is a :class:`LimitExceededError`."""
    if not isinstance(definition, Mapping):
        raise SystemDefinitionError(f'{where}: expected a mapping or a built-in name')
    unknown = set(definition) - SYSTEM_KEYS
    if unknown:
        raise SystemDefinitionError(
            f'{where}: unknown key(s) {shown_list(unknown)}; '
            f'allowed: {", ".join(sorted(SYSTEM_KEYS))}'
        )
    base = dict(definition)
    name = base.get('name', 'custom')
    if not isinstance(name, str):
        raise SystemDefinitionError(f'{where}.name: expected a string')
    if set(base) <= {'name', 'parameters'}:
        if name not in BUILTIN_SYSTEMS:
            raise UnknownSystemError(_unknown_message(name))
        overrides = base.get('parameters') or {}
        base = dict(BUILTIN_SYSTEMS[name], name=name)
        base['parameters'] = _parameters(
            {**base.get('parameters', {}), **_check_mapping(overrides, f'{where}.parameters')},
            where,
            allowed=set(BUILTIN_SYSTEMS[name].get('parameters', {})),
        )
    for key in ('states', 'controls', 'drift', 'inputs'):
        if key not in base:
            raise SystemDefinitionError(f'{where}: missing key {key!r}')
    states = _names(base['states'], 'states', where)
    limit = min(max_dimension, MAX_DIMENSION)
    if len(states) > limit:  # before any expression is parsed
        raise LimitExceededError(f'{where}.states: {len(states)} states is over the limit {limit}')
    controls = _names(base['controls'], 'controls', where)
    n, m = len(states), len(controls)
    if m >= n:
        raise SystemDefinitionError(
            f'{where}.controls: {m} controls for {n} states; the AGHF needs m < n'
        )
    parameters = _parameters(base.get('parameters') or {}, where)
    source = _source(states, controls, parameters, base)
    if source is None or (source not in _PARSED and _cached_inputs(source) is None):
        parsed = _parse(states, controls, parameters, base['drift'], base['inputs'],
                        base.get('complement'), where)
        if source is not None:
            _remember(source, parsed)
    pose = _pose(base.get('pose'), states, where)
    return System(name, states, controls, source, pose)


Parsed = tuple[tuple, tuple, tuple | None]
_PARSED: dict[str, Parsed] = {}
_PARSED_MAX = 128


def _parse(states: tuple[str, ...], controls: tuple[str, ...], parameters: Mapping[str, float],
           drift_list: Any, inputs_value: Any, complement_value: Any, where: str) -> Parsed:
    """Check the names and parse every expression: (drift, inputs, complement), or raise."""
    import sympy

    from .expressions import check_names, parse_expression

    n, m = len(states), len(controls)
    check_names([*states, *controls, *parameters], where)
    symbols = {s: sympy.Symbol(s, real=True) for s in states}

    def parse(text: Any, label: str) -> sympy.Expr:
        return parse_expression(text, symbols, parameters=parameters, where=f'{where}.{label}')

    if isinstance(drift_list, str) or not isinstance(drift_list, Sequence) or len(
        drift_list
    ) != n:
        raise SystemDefinitionError(f'{where}.drift: expected {n} expressions, one per state')
    drift = tuple(parse(e, f'drift[{i}]') for i, e in enumerate(drift_list))
    inputs = tuple(
        tuple(parse(e, f'inputs[{i}][{j}]') for j, e in enumerate(row))
        for i, row in enumerate(_matrix(inputs_value, n, m, 'inputs', where))
    )
    complement = None
    if complement_value is not None:
        complement = tuple(
            tuple(parse(e, f'complement[{i}][{j}]') for j, e in enumerate(row))
            for i, row in enumerate(
                _matrix(complement_value, n, n - m, 'complement', where)
            )
        )
    return drift, inputs, complement


def _remember(source: str, parsed: Parsed) -> None:
    if len(_PARSED) >= _PARSED_MAX:
        _PARSED.pop(next(iter(_PARSED), None), None)
    _PARSED[source] = parsed


def _expressions(source: str) -> Parsed:
    """The parsed expressions of a system's source (parsed once per process)."""
    parsed = _PARSED.get(source)
    if parsed is None:
        d = _definition(source)
        parsed = _parse(tuple(d['states']), tuple(d['controls']), d['parameters'], d['drift'],
                        d['inputs'], d['complement'], 'system')
        _remember(source, parsed)
    return parsed


@functools.lru_cache(maxsize=128)
def _definition(source: str) -> dict[str, Any]:
    return json.loads(source)


def _source(states: tuple[str, ...], controls: tuple[str, ...], parameters: Mapping[str, float],
            base: Mapping[str, Any]) -> str | None:
    """The definition as canonical JSON, or None if it is malformed (then parsing says how)."""
    n, m = len(states), len(controls)
    drift = base['drift']
    if isinstance(drift, str) or not isinstance(drift, Sequence) or len(drift) != n:
        return None
    try:
        inputs = _matrix(base['inputs'], n, m, 'inputs', 'system')
        complement = base.get('complement')
        if complement is not None:
            complement = _matrix(complement, n, n - m, 'complement', 'system')
    except SystemDefinitionError:
        return None
    entries = [*drift, *(e for row in inputs for e in row),
               *(e for row in complement or () for e in row)]
    if not all(isinstance(e, (str, numbers.Real)) and not isinstance(e, bool) for e in entries):
        return None
    return json.dumps({
        'states': list(states), 'controls': list(controls), 'parameters': dict(parameters),
        'drift': [_canonical(e) for e in drift],
        'inputs': [[_canonical(e) for e in row] for row in inputs],
        'complement': None if complement is None else [[_canonical(e) for e in row]
                                                       for row in complement],
    }, sort_keys=True)


def _canonical(entry: str | numbers.Real) -> str | int | float:
    """An expression entry as JSON keeps it: text, or the int or float the parser reads."""
    if isinstance(entry, str):
        return entry
    return int(entry) if isinstance(entry, numbers.Integral) else float(entry)


def _check_mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise SystemDefinitionError(f'{where}: expected a mapping of names to numbers')
    return value


def _parameters(value: Any, where: str, allowed: set[str] | None = None) -> dict[str, float]:
    out = {}
    for key, val in _check_mapping(value, f'{where}.parameters').items():
        if allowed is not None and key not in allowed:
            raise SystemDefinitionError(
                f'{where}.parameters: unknown parameter {shown(key)}; '
                f'allowed: {", ".join(sorted(allowed)) or "none"}'
            )
        out[str(key)] = finite_float(val, f'{where}.parameters.{shown(key)[1:-1]}')
    return out


def _pose(value: Any, states: tuple[str, ...], where: str) -> tuple[tuple[str, str], ...]:
    if value is None:
        return ()
    value = _check_mapping(value, f'{where}.pose')
    for key, state in value.items():
        if key not in POSE_KEYS:
            raise SystemDefinitionError(
                f'{where}.pose: unknown key {shown(key)}; allowed: {", ".join(POSE_KEYS)}'
            )
        if state not in states:
            raise SystemDefinitionError(f'{where}.pose.{key}: {shown(state)} is not a state')
    return tuple((str(k), str(v)) for k, v in value.items())


def _unknown_message(name: Any) -> str:
    return (
        f'system: unknown system {shown(name)}; built in: {", ".join(sorted(BUILTIN_SYSTEMS))} '
        '(or give a mapping with states, controls, drift and inputs)'
    )


def warm_up() -> None:
    """Load every built-in system once: parsed now (sympy imported), or known from the model
    cache; so that a long-lived process (the node) pays neither on its first request."""
    for name in BUILTIN_SYSTEMS:
        get_system(name)


def get_system(spec: str | Mapping[str, Any], max_dimension: int = MAX_DIMENSION) -> System:
    """A built-in system by name, or a user's system from its mapping (at most
    ``max_dimension`` states)."""
    if isinstance(spec, str):
        if spec not in BUILTIN_SYSTEMS:
            raise UnknownSystemError(_unknown_message(spec))
        return system_from_mapping(dict(BUILTIN_SYSTEMS[spec], name=spec),
                                   max_dimension=max_dimension)
    if isinstance(spec, Mapping):
        return system_from_mapping(spec, max_dimension=max_dimension)
    raise UnknownSystemError(_unknown_message(spec))


MAX_COMPLEMENT_CANDIDATES = 5000
"""Unit-vector complements compared along the curve; beyond this many, QR pivoting picks one."""


def complement_columns(system: System, points: np.ndarray) -> tuple[int, ...]:
    """Which unit vectors e_i make the complement F_c of F (step S1), chosen along a curve.

    ``points`` (K x n) are the initial curve's states, both ends included. For a constant F any
    independent choice serves everywhere (QR with column pivoting of the projector off span F).
    For a state-dependent F, among the unit-vector sets, the one whose smallest
    ``|det [F_c | F(x)]|`` over the points (F's columns normalised) is largest: a complement
    valid along the whole motion, not only at the start. Empty when the definition gives its own.
    """
    if system.has_complement:
        return ()
    if compiled_inputs(system).constant:  # the same F everywhere: one choice per system
        return _constant_complement_columns(system)
    return _complement_along(system, _inputs_function(system), points, constant=False)


@functools.lru_cache(maxsize=64)
def _constant_complement_columns(system: System) -> tuple[int, ...]:
    """:func:`complement_columns` of a system whose F is constant (0.2 ms a plan saved): kept
    with its compiled inputs (the disk cache), so a known system needs no QR (scipy.linalg)."""
    inputs, count = compiled_inputs(system), system.n - system.m
    if (inputs.columns is not None and len(set(inputs.columns)) == count
            and all(0 <= c < system.n for c in inputs.columns)):
        return tuple(sorted(inputs.columns))
    return _complement_along(system, inputs.function, np.zeros((1, system.n)), constant=True)


def _complement_along(system: System, inputs: Callable[..., Any], points: np.ndarray,
                      constant: bool) -> tuple[int, ...]:
    """:func:`complement_columns` from F (``inputs``) at ``points`` (one for a constant F)."""
    from scipy.linalg import qr

    n, m = system.n, system.m
    points = np.atleast_2d(np.asarray(points, dtype=float))
    with np.errstate(all='ignore'):
        F = np.stack([np.array(inputs(*x), dtype=float) for x in points])
    finite = np.all(np.isfinite(F), axis=(1, 2))
    if not finite[0] or np.linalg.matrix_rank(F[0]) < m:
        raise SystemDefinitionError(
            'system.inputs: F(x) is not of full column rank at the start state; '
            'each control must move the state in a direction of its own'
        )
    P0 = np.eye(n) - F[0] @ np.linalg.pinv(F[0])
    _, _, piv = qr(P0, pivoting=True)
    pivoted = tuple(sorted(int(i) for i in piv[: n - m]))
    if constant or math.comb(n, n - m) > MAX_COMPLEMENT_CANDIDATES:
        return pivoted
    F = F[finite]
    F = F / np.maximum(np.linalg.norm(F, axis=1, keepdims=True), 1e-300)
    best, best_score = pivoted, -1.0
    for cols in itertools.combinations(range(n), n - m):
        # det [E_c | F] is the minor of F on the rows not in cols, up to sign.
        rows = [i for i in range(n) if i not in cols]
        score = float(np.min(np.abs(np.linalg.det(F[:, rows, :]))))
        if score > best_score * (1 + 1e-9) or (cols == pivoted and score >= best_score):
            best, best_score = cols, score
    return tuple(best)


@dataclass(frozen=True)
class CompiledInputs:
    """F(x) compiled to numpy (for the numeric choice of the complement), whether F is
    constant and then the complement's columns: what a plan needs of a system before its
    model, known without sympy (or scipy) when cached."""

    function: Callable[..., Any]
    constant: bool
    columns: tuple[int, ...] | None = None


@functools.lru_cache(maxsize=64)
def compiled_inputs(system: System) -> CompiledInputs:
    """The system's :class:`CompiledInputs`, from the model cache or compiled (and cached).

    The cache entry also tells a later process that this code version parsed the definition
    without error, so that it need not parse it again to check it.
    """
    cached = _cached_inputs(system.source)
    if cached is not None:
        return cached
    import sympy

    F = sympy.Matrix(system.inputs)
    from . import codegen

    fn = codegen.lambdify(list(system.symbols), F)
    columns = None
    if not F.free_symbols and not system.has_complement:
        try:
            columns = _complement_along(system, fn, np.zeros((1, system.n)), constant=True)
        except SystemDefinitionError:
            pass  # raised again where the plan asks for the columns
    compiled = CompiledInputs(fn, not F.free_symbols, columns)
    try:
        model_cache.store('system', system.source, {
            'inputs': model_cache.function_record(fn), 'constant': compiled.constant,
            'columns': None if columns is None else list(columns)})
    except model_cache.UncacheableError:
        pass
    return compiled


def _inputs_function(system: System) -> Callable[..., Any]:
    """F(x) compiled to numpy."""
    return compiled_inputs(system).function


@functools.lru_cache(maxsize=128)
def _cached_inputs(source: str) -> CompiledInputs | None:
    data = model_cache.load('system', source)
    if not isinstance(data, dict) or not isinstance(data.get('constant'), bool):
        return None
    columns = data.get('columns')
    if columns is not None and not (isinstance(columns, list) and all(
            isinstance(c, int) and not isinstance(c, bool) for c in columns)):
        return None
    try:
        return CompiledInputs(model_cache.restore_function(data.get('inputs')), data['constant'],
                              None if columns is None else tuple(columns))
    except ValueError:
        return None


def complement_matrix(system: System, columns: tuple[int, ...]) -> sympy.Matrix:
    """F_c (n x (n-m)): the user's, or built from the chosen unit vectors (step S1).

    For a constant F, the unit vectors projected off span F and orthogonalised by Gram-Schmidt
    (an orthogonal complement, constant). For a state-dependent F, the unit vectors themselves:
    constant and bounded, and [F_c | F] is invertible wherever F's other rows are, which the
    planner checks along the curve; an orthogonal complement would be rational in x and make
    the symbolic derivation grow without bound.
    """
    import sympy

    if system.complement is not None:
        return sympy.Matrix(system.complement)
    n = system.n
    F = sympy.Matrix(system.inputs)
    if F.free_symbols:  # the unit vectors themselves: constant, and F_bar stays simple
        return sympy.Matrix.hstack(*(sympy.eye(n)[:, i] for i in columns))
    P = sympy.eye(n) - F * (F.T * F).inv() * F.T
    cols: list[sympy.Matrix] = []
    for i in columns:
        c = P[:, i]
        for q in cols:
            c = c - q * ((q.T * c)[0] / (q.T * q)[0])
        cols.append(c.applyfunc(sympy.cancel))
    return sympy.Matrix.hstack(*cols)
