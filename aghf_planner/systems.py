"""Affine control systems ``xdot = h(x) + F(x) u``: definitions, built-ins and the complement F_c.

A :class:`System` holds sympy expressions parsed from text by the whitelist parser of
:mod:`aghf_planner.expressions`; built-in systems are written as the same mappings a user writes
in YAML, so every system goes through one code path.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy

from . import codegen
from .errors import SystemDefinitionError, UnknownSystemError, shown, shown_list
from .expressions import check_names, finite_float, parse_expression

SYSTEM_KEYS = frozenset(
    {'name', 'states', 'controls', 'parameters', 'drift', 'inputs', 'complement', 'pose'}
)
POSE_KEYS = ('x', 'y', 'z', 'yaw')
MAX_DIMENSION = 64


@dataclass(frozen=True)
class System:
    """An affine control system with named states and controls, as sympy expressions."""

    name: str
    states: tuple[str, ...]
    controls: tuple[str, ...]
    drift: tuple[sympy.Expr, ...]
    inputs: tuple[tuple[sympy.Expr, ...], ...]
    complement: tuple[tuple[sympy.Expr, ...], ...] | None = None
    pose: tuple[tuple[str, str], ...] = ()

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


def system_from_mapping(definition: Mapping[str, Any], where: str = 'system') -> System:
    """Build a :class:`System` from a YAML-style mapping, parsing expressions safely."""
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
    controls = _names(base['controls'], 'controls', where)
    n, m = len(states), len(controls)
    if n > MAX_DIMENSION:
        raise SystemDefinitionError(f'{where}.states: {n} states, more than {MAX_DIMENSION}')
    if m >= n:
        raise SystemDefinitionError(
            f'{where}.controls: {m} controls for {n} states; the AGHF needs m < n'
        )
    parameters = _parameters(base.get('parameters') or {}, where)
    check_names([*states, *controls, *parameters], where)
    symbols = {s: sympy.Symbol(s, real=True) for s in states}

    def parse(text: Any, label: str) -> sympy.Expr:
        return parse_expression(text, symbols, parameters=parameters, where=f'{where}.{label}')

    drift_list = base['drift']
    if isinstance(drift_list, str) or not isinstance(drift_list, Sequence) or len(
        drift_list
    ) != n:
        raise SystemDefinitionError(f'{where}.drift: expected {n} expressions, one per state')
    drift = tuple(parse(e, f'drift[{i}]') for i, e in enumerate(drift_list))
    inputs = tuple(
        tuple(parse(e, f'inputs[{i}][{j}]') for j, e in enumerate(row))
        for i, row in enumerate(_matrix(base['inputs'], n, m, 'inputs', where))
    )
    complement = None
    if base.get('complement') is not None:
        complement = tuple(
            tuple(parse(e, f'complement[{i}][{j}]') for j, e in enumerate(row))
            for i, row in enumerate(
                _matrix(base['complement'], n, n - m, 'complement', where)
            )
        )
    pose = _pose(base.get('pose'), states, where)
    return System(name, states, controls, drift, inputs, complement, pose)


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


def get_system(spec: str | Mapping[str, Any]) -> System:
    """A built-in system by name, or a user's system from its mapping."""
    if isinstance(spec, str):
        if spec not in BUILTIN_SYSTEMS:
            raise UnknownSystemError(_unknown_message(spec))
        return system_from_mapping(dict(BUILTIN_SYSTEMS[spec], name=spec))
    if isinstance(spec, Mapping):
        return system_from_mapping(spec)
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
    if system.complement is not None:
        return ()
    from scipy.linalg import qr

    n, m = system.n, system.m
    points = np.atleast_2d(np.asarray(points, dtype=float))
    constant = not _inputs_vary(system)
    if constant:
        points = points[:1]
    with np.errstate(all='ignore'):
        F = np.stack([np.array(_inputs_function(system)(*x), dtype=float) for x in points])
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


@functools.lru_cache(maxsize=64)
def _inputs_vary(system: System) -> bool:
    """Whether F depends on the state."""
    return bool(sympy.Matrix(system.inputs).free_symbols)


@functools.lru_cache(maxsize=64)
def _inputs_function(system: System):
    """F(x) compiled to numpy, for the numeric choice of the complement at the start."""
    return codegen.lambdify(list(system.symbols), sympy.Matrix(system.inputs))


def complement_matrix(system: System, columns: tuple[int, ...]) -> sympy.Matrix:
    """F_c (n x (n-m)): the user's, or built from the chosen unit vectors (step S1).

    For a constant F, the unit vectors projected off span F and orthogonalised by Gram-Schmidt
    (an orthogonal complement, constant). For a state-dependent F, the unit vectors themselves:
    constant and bounded, and [F_c | F] is invertible wherever F's other rows are, which the
    planner checks along the curve; an orthogonal complement would be rational in x and make
    the symbolic derivation grow without bound.
    """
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
