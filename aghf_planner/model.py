"""Symbolic steps S1-S2, done once per system: the flowed system, its F-bar and Lagrangian.

The Lagrangian is a weighted sum of squares, ``L(x, v) = sum_i d_i w_i(x, v)**2`` with
``w = F_bar(x)^{-1} (v - h(x))`` and ``D = diag(d)``; that equals ``(v - h)^T G (v - h)`` with
``G = F_bar^{-T} D F_bar^{-1}``. Only ``h``, ``F_bar`` and their first and second derivatives are
symbolic; ``F_bar^{-1}`` is applied numerically at every point (a symbolic inverse of a dense
state-dependent ``F_bar`` grows without bound, and takes minutes for four states). The penalty
stays a number, so one compiled model serves every penalty. For free terminal time the system is
first augmented with ``(tau, a)`` as in the paper.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import sympy

from . import codegen
from .systems import System, complement_matrix

TAU = 'tau'
SCALE = 'a'
# Internal symbols start with '__', which no user name may (expressions.check_names), so they
# never collide with a system's states; the augmented states keep the names tau and a unless
# the system has states of those names.
_INTERNAL = '__aghf_'


class ArrayFunction:
    """A sympy array of expressions compiled to numpy and evaluated at many points at once.

    Only the non-zero entries are compiled (with common-subexpression elimination, symbols
    under generated names, derivatives of abs, min and max taken almost everywhere: see
    :mod:`aghf_planner.codegen`); the call returns an array of shape ``(N, *shape)`` for ``N``
    points given as the columns of ``args``.
    """

    def __init__(self, expressions: Sequence[sympy.Expr], shape: tuple[int, ...], args):
        flat = [codegen.almost_everywhere(e) for e in expressions]
        nonzero = [(i, e) for i, e in enumerate(flat) if e != 0]
        self.shape = shape
        self.size = int(np.prod(shape))
        self._index = [i for i, _ in nonzero]
        self.nonzero = bool(nonzero)
        self._fn = (
            codegen.lambdify(args, [e for _, e in nonzero], modules='numpy', cse=True)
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
    components; ``control_slice`` picks the original system's controls out of ``w`` (for free
    terminal time these are ``a * u``). ``drift`` and ``fbar_terms`` are ``h``, ``F_bar`` and their
    first and second derivatives in x (the derivative index last), compiled; ``closed_form``, when
    ``F_bar`` is simple enough to invert symbolically, is ``w``, ``(w, dw/dz)`` and ``d2w/dz2``
    compiled from that inverse (faster per call than the numeric path).
    """

    system: System
    free_terminal_time: bool
    names: tuple[str, ...]
    n_penalised: int
    control_slice: slice
    drift: tuple[ArrayFunction, ArrayFunction, ArrayFunction]
    fbar_terms: tuple[ArrayFunction, ArrayFunction, ArrayFunction]
    dynamics: Callable[..., list]
    slip_dynamics: Callable[..., list]
    closed_form: tuple[ArrayFunction, ArrayFunction, ArrayFunction] | None = None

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

    def fbar(self, *x_columns: np.ndarray) -> np.ndarray:
        """``F_bar`` at N points, (N, n, n)."""
        return self.fbar_terms[0](*x_columns)

    def residual(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``w = F_bar(x)^{-1} (v - h(x))`` at N points (rows of x and v), (N, n)."""
        cols = tuple(x.T)
        if self.closed_form is not None:
            return self.closed_form[0](*cols, *v.T)
        r = v - self.drift[0](*cols)
        return np.linalg.solve(self.fbar_terms[0](*cols), r[:, :, None])[:, :, 0]

    def residual_derivatives(self, x: np.ndarray, v: np.ndarray, order: int):
        """``w``, ``dw/dz`` (N, n, 2n) and, for ``order`` 2, ``d2w/dz2`` (N, n, 2n, 2n).

        z = (x, v). From ``F_bar w = v - h``: ``dw = F_bar^{-1} (d(v - h) - dF_bar w)``, and once
        more for the second derivatives (zero in v twice, as w is affine in v). Terms whose
        symbolic derivative is zero are skipped.
        """
        cols = tuple(x.T)
        N, n = len(x), self.n
        if self.closed_form is not None:
            wJ = self.closed_form[1](*cols, *v.T)
            S = self.closed_form[2](*cols, *v.T) if order >= 2 else None
            return wJ[:, :n], wJ[:, n:].reshape(N, n, 2 * n), S
        h, dh, d2h = self.drift
        F, dF, d2F = self.fbar_terms
        Finv = np.linalg.inv(F(*cols))
        w = np.matmul(Finv, (v - h(*cols))[:, :, None])[:, :, 0]
        # dw/dx_k = F^-1 (-dh/dx_k - dF/dx_k w);  dw/dv = F^-1
        rhs = -dh(*cols)
        dFb = dF(*cols) if dF.nonzero else None  # (N, i, m, k)
        if dFb is not None:
            rhs -= np.matmul(dFb.transpose(0, 1, 3, 2), w[:, None, :, None])[..., 0]
        Jx = np.matmul(Finv, rhs)
        J = np.concatenate([Jx, Finv], axis=2)
        if order < 2:
            return w, J, None
        S = np.zeros((N, n, 2 * n, 2 * n))
        rhs2 = -d2h(*cols) if d2h.nonzero else np.zeros((N, n, n, n))
        if d2F.nonzero:  # - d2F/dx_j dx_k w
            rhs2 -= np.matmul(d2F(*cols).transpose(0, 1, 3, 4, 2),
                              w[:, None, None, :, None])[..., 0]
        if dFb is not None:  # - dF/dx_j dw/dx_k - dF/dx_k dw/dx_j
            T = np.matmul(dFb.transpose(0, 3, 1, 2), Jx[:, None]).transpose(0, 2, 1, 3)
            rhs2 -= T + T.transpose(0, 1, 3, 2)
            # d2w/dx_j dv_k = -F^-1 dF/dx_j F^-1
            Sxv = -np.matmul(np.matmul(Finv[:, None], dFb.transpose(0, 3, 1, 2)), Finv[:, None])
            S[:, :, :n, n:] = Sxv.transpose(0, 2, 1, 3)
            S[:, :, n:, :n] = Sxv.transpose(0, 2, 3, 1)
        S[:, :, :n, :n] = np.matmul(Finv, rhs2.reshape(N, n, n * n)).reshape(N, n, n, n)
        return w, J, S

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
    Fc_true = Fc
    n, m = system.n, system.m
    names = system.states
    if free_terminal_time:
        tau = sympy.Symbol(f'{_INTERNAL}tau', real=True)
        a = sympy.Symbol(f'{_INTERNAL}a', real=True)
        x += [tau, a]
        names = (*names, *(nm if nm not in names else f'{nm}_aug' for nm in (TAU, SCALE)))
        h = sympy.Matrix.vstack(h * a**2, sympy.Matrix([a**2, 0]))
        F = sympy.diag(F * a, sympy.Matrix([[1]]))
        F = sympy.Matrix.vstack(F[:n, :], sympy.zeros(1, m + 1), F[n:, :])
        Fc = sympy.Matrix.vstack(
            sympy.Matrix.hstack(Fc, sympy.zeros(n, 1)),
            sympy.Matrix([[0] * (n - m) + [1], [0] * (n - m + 1)]),
        )
    fbar = sympy.Matrix.hstack(Fc, F)
    n_pen = Fc.shape[1]
    u = [sympy.Symbol(f'{_INTERNAL}u{i}', real=True) for i in range(m)]
    c = [sympy.Symbol(f'{_INTERNAL}c{i}', real=True) for i in range(n - m)]
    f_true = sympy.Matrix(system.drift) + sympy.Matrix(system.inputs) * sympy.Matrix(u)
    return FlowModel(
        system=system,
        free_terminal_time=free_terminal_time,
        names=names,
        n_penalised=n_pen,
        control_slice=slice(n_pen, n_pen + m),
        drift=_with_derivatives(list(h), (len(x),), x),
        fbar_terms=_with_derivatives(list(fbar), fbar.shape, x),
        closed_form=_closed_form(fbar, h, x),
        dynamics=codegen.lambdify([list(system.symbols), u], list(f_true),
                                  modules=['math', 'numpy']),
        slip_dynamics=codegen.lambdify([list(system.symbols), u + c],
                                       list(f_true + Fc_true * sympy.Matrix(c)),
                                       modules=['math', 'numpy']),
    )


SYMBOLIC_INVERSE_ENTRIES = 1
"""F_bar is inverted symbolically when its entries depend on at most this many of the system's
states per row, on average (each state an entry depends on counts, the free-time augmentation's
a does not: constant F_bar, a column whose entries each depend on one state, and its
augmentation F a). Beyond that the inverse's expressions and their second derivatives grow
too fast (bench/bench_derivation.py: one column whose entries all depend on every state took
34 s at n = 8 in closed form, 1.3 s without)."""


def _closed_form(fbar: sympy.Matrix, h: sympy.Matrix, x: list[sympy.Symbol]):
    """``w``, ``(w, dw/dz)`` and ``d2w/dz2`` from the symbolic inverse, or None (see above)."""
    dim = len(x)
    varying = sum(1 for e in fbar for xi in e.free_symbols if not xi.name.startswith(_INTERNAL))
    if varying > SYMBOLIC_INVERSE_ENTRIES * dim:
        return None
    v = [sympy.Symbol(f'{_INTERNAL}v{i}', real=True) for i in range(dim)]
    z = x + v
    w = fbar.inv(method='LU') * (sympy.Matrix(v) - h)
    jac = w.jacobian(z)
    hess = [jac[i, :].jacobian(z) for i in range(dim)]
    return (
        ArrayFunction(list(w), (dim,), z),
        ArrayFunction(list(w) + list(jac), (dim * (1 + 2 * dim),), z),
        ArrayFunction([e for H in hess for e in H], (dim, 2 * dim, 2 * dim), z),
    )


def _gradient(expr: sympy.Expr, x: list[sympy.Symbol]) -> list[sympy.Expr]:
    """The derivatives of ``expr`` in each of ``x``; those it does not depend on are 0 at once
    (a dense system's Hessians are mostly zero entries, and sympy's diff has a cost per call)."""
    depends = expr.free_symbols if expr != 0 else set()
    return [sympy.diff(expr, xi) if xi in depends else sympy.S.Zero for xi in x]


def _with_derivatives(entries: list[sympy.Expr], shape: tuple[int, ...], x: list[sympy.Symbol]
                      ) -> tuple[ArrayFunction, ArrayFunction, ArrayFunction]:
    """Entries (a flattened array of ``shape``) and their first and second derivatives in x."""
    dim = len(x)
    d1 = [_gradient(e, x) for e in entries]
    d2 = []
    for row in d1:  # the Hessian of an entry is symmetric: differentiate each pair once
        hessian = [[sympy.S.Zero] * dim for _ in range(dim)]
        for k, dk in enumerate(row):
            for j, value in enumerate(_gradient(dk, x[k:]), start=k):
                hessian[k][j] = hessian[j][k] = value
        d2.append(hessian)
    return (
        ArrayFunction(entries, shape, x),
        ArrayFunction([e for row in d1 for e in row], (*shape, dim), x),
        ArrayFunction([e for row in d2 for r1 in row for e in r1], (*shape, dim, dim), x),
    )
