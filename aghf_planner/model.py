"""Symbolic steps S1-S2, done once per system: the flowed system, its F-bar and Lagrangian.

The Lagrangian is a weighted sum of squares, ``L(x, v) = sum_i d_i w_i(x, v)**2`` with
``w = F_bar(x)^{-1} (v - h(x))`` and ``D = diag(d)``; that equals ``(v - h)^T G (v - h)`` with
``G = F_bar^{-T} D F_bar^{-1}``. Keeping ``w`` (and not ``L``) symbolic makes the penalty a number
instead of a symbol, so one compiled model serves every penalty, and its derivatives are cheap.
For free terminal time the system is first augmented with ``(tau, a)`` as in the paper.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import sympy

from .systems import System, complement_matrix

TAU = 'tau'
SCALE = 'a'


class ArrayFunction:
    """A sympy array of expressions compiled to numpy and evaluated at many points at once.

    Only the non-zero entries are compiled (with common-subexpression elimination); the call
    returns an array of shape ``(N, *shape)`` for ``N`` points given as the columns of ``args``.
    """

    def __init__(self, expressions: Sequence[sympy.Expr], shape: tuple[int, ...], args):
        flat = list(expressions)
        nonzero = [(i, e) for i, e in enumerate(flat) if e != 0]
        self.shape = shape
        self.size = int(np.prod(shape))
        self._index = [i for i, _ in nonzero]
        self._fn = (
            sympy.lambdify(args, [e for _, e in nonzero], modules='numpy', cse=True)
            if nonzero
            else None
        )

    def __call__(self, *columns: np.ndarray) -> np.ndarray:
        count = len(columns[0])
        out = np.zeros((count, self.size))
        if self._fn is not None:
            values = self._fn(*columns)
            for i, value in zip(self._index, values):
                out[:, i] = value
        return out.reshape((count, *self.shape))


@dataclass(frozen=True)
class FlowModel:
    """The system the heat flow evolves (augmented for free terminal time), compiled.

    ``w(x, v)`` has its ``n_penalised`` complement components first, then the control
    components; ``residual_with_jacobian`` gives ``w`` and ``dw/d(x, v)`` from one call (they
    share most subexpressions); ``control_slice`` picks the original system's controls out of
    ``w`` (for free terminal time these are ``a * u``).
    """

    system: System
    free_terminal_time: bool
    names: tuple[str, ...]
    n_penalised: int
    control_slice: slice
    residual: ArrayFunction
    residual_with_jacobian: ArrayFunction
    residual_hessian: ArrayFunction
    fbar: ArrayFunction
    dynamics: Callable[..., list]

    @property
    def n(self) -> int:
        """Dimension of the flowed curve."""
        return len(self.names)

    @property
    def tau_index(self) -> int | None:
        """Index of the true-time state tau (free terminal time only)."""
        return self.n - 2 if self.free_terminal_time else None

    @property
    def scale_index(self) -> int | None:
        """Index of the time-scale state a, with d tau / dt = a**2 (free terminal time only)."""
        return self.n - 1 if self.free_terminal_time else None

    def weights(self, penalty: float) -> np.ndarray:
        """The diagonal of D: the penalty on the complement directions, one on the controls."""
        d = np.ones(self.n)
        d[: self.n_penalised] = penalty
        return d


@functools.lru_cache(maxsize=64)
def flow_model(system: System, free_terminal_time: bool, columns: tuple[int, ...]) -> FlowModel:
    """Derive and compile the flowed system's ``w``, its derivatives and ``F_bar`` (S1-S2).

    Cached: a second plan for the same system (and the same complement) pays no derivation.
    """
    x = list(system.symbols)
    h = sympy.Matrix(system.drift)
    F = sympy.Matrix(system.inputs)
    Fc = complement_matrix(system, columns)
    n, m = system.n, system.m
    names = system.states
    if free_terminal_time:
        tau, a = sympy.Symbol(TAU, real=True), sympy.Symbol(SCALE, real=True)
        x += [tau, a]
        names = (*names, TAU, SCALE)
        h = sympy.Matrix.vstack(h * a**2, sympy.Matrix([a**2, 0]))
        F = sympy.diag(F * a, sympy.Matrix([[1]]))
        F = sympy.Matrix.vstack(F[:n, :], sympy.zeros(1, m + 1), F[n:, :])
        Fc = sympy.Matrix.vstack(
            sympy.Matrix.hstack(Fc, sympy.zeros(n, 1)),
            sympy.Matrix([[0] * (n - m) + [1], [0] * (n - m + 1)]),
        )
    fbar = sympy.Matrix.hstack(Fc, F)
    dim = len(x)
    v = [sympy.Symbol(f'_v{i}', real=True) for i in range(dim)]
    z = x + v
    w = fbar.inv(method='LU') * (sympy.Matrix(v) - h)
    jac = w.jacobian(z)
    hess = [jac[i, :].jacobian(z) for i in range(dim)]
    n_pen = Fc.shape[1]
    u = list(sympy.symbols(f'_u0:{m}', real=True))
    f_true = sympy.Matrix(system.drift) + sympy.Matrix(system.inputs) * sympy.Matrix(u)
    return FlowModel(
        system=system,
        free_terminal_time=free_terminal_time,
        names=names,
        n_penalised=n_pen,
        control_slice=slice(n_pen, n_pen + m),
        residual=ArrayFunction(list(w), (dim,), z),
        residual_with_jacobian=ArrayFunction(list(w) + list(jac), (dim * (1 + 2 * dim),), z),
        residual_hessian=ArrayFunction(
            [e for H in hess for e in H], (dim, 2 * dim, 2 * dim), z
        ),
        fbar=ArrayFunction(list(fbar), (dim, dim), x),
        dynamics=sympy.lambdify([list(system.symbols), u], list(f_true),
                                modules=['math', 'numpy']),
    )
