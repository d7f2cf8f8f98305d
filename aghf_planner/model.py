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
import logging
import types
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from . import kernels, model_cache
from .errors import SystemDefinitionError
from .systems import System, compiled_inputs, complement_matrix

if TYPE_CHECKING:  # sympy is imported only to derive a model, never for a cached one
    import sympy

log = logging.getLogger(__name__)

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
    :meth:`record` and :meth:`from_record` turn it into data for the disk cache and back.
    """

    def __init__(self, expressions: Sequence[sympy.Expr], shape: tuple[int, ...], args):
        from . import codegen

        flat = [codegen.almost_everywhere(e) for e in expressions]
        for e in flat:
            stuck = codegen.not_differentiated(e)
            if stuck is not None:
                raise SystemDefinitionError(
                    f'system: abs({stuck}) has no closed-form derivative, as {stuck} may not '
                    'be real: write it so that the argument of abs is real, e.g. '
                    'sqrt(abs(x)) for abs(sqrt(x))')
        nonzero = [(i, e) for i, e in enumerate(flat) if e != 0]
        # the entries that vary first, the constants last: a call stacks the first at once
        nonzero.sort(key=lambda item: not getattr(item[1], 'free_symbols', ()))
        self._setup(shape, [i for i, _ in nonzero],
                    _lambdify(args, [e for _, e in nonzero], 'numpy') if nonzero else None)

    def _setup(self, shape: tuple[int, ...], index: list[int], fn: Callable | None) -> None:
        self.shape = tuple(shape)
        self.size = int(np.prod(shape))
        self._index = index
        self.nonzero = bool(index)
        self._fn = fn
        self._varying: int | None = None  # how many leading values are arrays (first call)
        self._stacked = False

    def record(self) -> dict[str, Any]:
        """The compiled function as data (JSON-able), for the disk cache."""
        return {'shape': list(self.shape), 'index': self._index,
                'fn': None if self._fn is None else model_cache.function_record(self._fn)}

    @classmethod
    def from_record(cls, data: dict[str, Any]) -> ArrayFunction:
        """The function of a :meth:`record`; ValueError if the record is malformed."""
        try:
            shape = tuple(int(d) for d in data['shape'])
            index = [int(i) for i in data['index']]
            fn = None if data['fn'] is None else model_cache.restore_function(data['fn'])
        except (KeyError, TypeError) as exc:
            raise ValueError(f'malformed cached array function ({exc})') from None
        if (fn is None) != (not index) or any(not 0 <= i < int(np.prod(shape)) for i in index):
            raise ValueError('malformed cached array function (index)')
        restored = cls.__new__(cls)
        restored._setup(shape, index, fn)
        return restored

    def __call__(self, *columns: np.ndarray) -> np.ndarray:
        count = len(columns[0])
        out = np.zeros((count, self.size))
        if self._fn is not None:
            values = self._fn(*columns)
            if self._varying is None:
                self._varying = _leading_arrays(values)
                self._columns = (np.array(self._index[: self._varying], dtype=np.intp),
                                 np.array(self._index[self._varying:], dtype=np.intp))
                # every entry an array, in order, of a vector: the stacked values are the rows
                self._stacked = (len(self.shape) == 1 and self._varying == self.size
                                 and self._index == list(range(self.size)))
            if self._stacked:
                return np.array(values).T
            k = self._varying
            if k >= 0:
                varying, constant = self._columns
                if k:
                    out[:, varying] = np.array(values[:k]).T
                if len(constant):
                    out[:, constant] = values[k:]
            else:
                for i, value in zip(self._index, values):
                    out[:, i] = value
        return out.reshape((count, *self.shape))


def _leading_arrays(values: Sequence[Any]) -> int:
    """How many of ``values`` are arrays, when those come first and numbers after (-1 else)."""
    arrays = [np.ndim(v) > 0 for v in values]
    k = arrays.index(False) if False in arrays else len(arrays)
    return k if not any(arrays[k:]) else -1


@dataclass(frozen=True)
class FlowModel:
    """The system the heat flow evolves (augmented for free terminal time), compiled.

    ``w(x, v)`` has its ``n_penalised`` complement components first, then the control
    components; ``control_slice`` picks the original system's controls out of ``w`` (for free
    terminal time these are ``a * u``). ``drift`` and ``fbar_terms`` are ``h``, ``F_bar`` and their
    first and second derivatives in x (the derivative index last), compiled; ``closed_form``, when
    ``F_bar`` is simple enough to invert symbolically, is that inverse, ``w``, ``(w, dw/dz)`` and
    ``d2w/dz2`` compiled (faster per call than the numeric path; the last holds w and dw/dz too,
    so that the Hessian needs one call).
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
    closed_form: tuple[ArrayFunction, ArrayFunction, ArrayFunction, ArrayFunction] | None = None
    kernel_source: str | None = None
    """C source of the closed form's action, gradient and Hessian (:mod:`.kernels`), or None."""
    origin: str = field(default='derived', compare=False)
    """How this process got the model: 'derived' (sympy) or 'disk' (the model cache)."""

    def source_for_plan(self) -> str:
        """How a plan got this model: its :attr:`origin` the first time, then 'memory'.

        For ``stats['model_source']``: 'memory' means no derivation or load ran in this plan
        (an earlier plan, or the solver process's warm-up, had the model ready).
        """
        if _SERVED.get(id(self)) is self:
            return 'memory'
        _serve(self)
        return self.origin

    @property
    def kernel(self) -> kernels.Kernel | None:
        """The compiled kernel of this model (compiled on first use), or None: numpy then."""
        return kernels.load(self.kernel_source, self.n, self.system.n, self.system.m)

    @property
    def n(self) -> int:
        """Dimension of the flowed curve."""
        return len(self.names)

    @property
    def affine(self) -> bool:
        """Whether ``w`` is affine in ``(x, v)`` (h affine, F_bar constant: a linear system with
        fixed terminal time), so that the discrete action is quadratic in the curve."""
        return not self.drift[2].nonzero and not self.fbar_terms[1].nonzero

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

    def conditioned(self, *x_columns: np.ndarray, limit: float) -> bool:
        """Whether ``F_bar`` is surely conditioned better than ``limit`` at every point: its
        condition number in the Frobenius norm (at least the 2-norm one) from the closed-form
        inverse is below it. False when that does not tell (no closed form, not finite)."""
        if self.closed_form is None:
            return False
        with np.errstate(all='ignore'):  # a singular point gives inf or nan: not passed
            F, inverse = self.fbar(*x_columns), self.closed_form[0](*x_columns)
            bound = np.sqrt(np.einsum('kij,kij->k', F, F)
                            * np.einsum('kij,kij->k', inverse, inverse))
        return bool(np.all(bound < limit))

    def residual(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``w = F_bar(x)^{-1} (v - h(x))`` at N points (rows of x and v), (N, n)."""
        cols = tuple(x.T)
        if self.closed_form is not None:
            return self.closed_form[1](*cols, *v.T)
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
            if order < 2:
                wJ = self.closed_form[2](*cols, *v.T)
                return wJ[:, :n], wJ[:, n:].reshape(N, n, 2 * n), None
            wJS = self.closed_form[3](*cols, *v.T)
            first = n * (1 + 2 * n)
            return (wJS[:, :n], wJS[:, n:first].reshape(N, n, 2 * n),
                    wJS[:, first:].reshape(N, n, 2 * n, 2 * n))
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


# The models some plan (or the warm-up) has had, by identity (a model is not hashable).
_SERVED: weakref.WeakValueDictionary[int, FlowModel] = weakref.WeakValueDictionary()


def _serve(model: FlowModel) -> FlowModel:
    _SERVED[id(model)] = model
    return model


@functools.lru_cache(maxsize=64)
def flow_model(system: System, free_terminal_time: bool, columns: tuple[int, ...]) -> FlowModel:
    """The compiled flowed system (S1-S2): from the disk cache, else derived (and cached).

    Cached in memory too: a second plan for the same system (and complement) pays nothing.
    """
    key = f'{system.source}\nfree_terminal_time={free_terminal_time}\ncolumns={list(columns)}'
    model = _load_model(system, key)
    if model is None:
        model = derive_flow_model(system, free_terminal_time, columns)
        _store_model(model, key)
        compiled_inputs(system)  # its cache entry tells a new process the system is known
    return model


def warm_up() -> int:
    """Derive (or load) the model and kernel of every built-in system, fixed and free time
    (without a kernel, import scipy's LAPACK, which the numpy path needs).

    For a long-lived process (the node's solver process): its first plan of a built-in system
    then finds the model in memory. Returns how many models are ready.
    """
    from .systems import BUILTIN_SYSTEMS, complement_columns, get_system

    ready = 0
    for name in BUILTIN_SYSTEMS:
        system = get_system(name)
        columns = complement_columns(system, np.zeros(system.n))
        for free_terminal_time in (False, True):
            model = _serve(flow_model(system, free_terminal_time, columns))
            if model.kernel is None:  # the numpy path's LAPACK, imported now as well
                import scipy.linalg  # noqa: F401
            ready += 1
    return ready


def _load_model(system: System, key: str) -> FlowModel | None:
    data = model_cache.load('model', key)
    if data is None:
        return None
    try:
        values = {name: _decode(value) for name, value in data.items()}
        return FlowModel(system=system, origin='disk', **values)
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        log.info('model cache: entry for %s not usable (%s), deriving it', system.name, exc)
        return None


def _store_model(model: FlowModel, key: str) -> None:
    try:
        data = {f.name: _encode(getattr(model, f.name)) for f in fields(model)
                if f.name not in ('system', 'origin')}
    except model_cache.UncacheableError as exc:
        log.info('model of %s not cached: %s', model.system.name, exc)
        return
    model_cache.store('model', key, data)


def _encode(value: Any) -> Any:
    """A field of a :class:`FlowModel` as JSON-able data (see :func:`_decode`).

    A field of another type makes the model uncacheable (it still works, derived in every
    process): give that type a tag here and in :func:`_decode`.
    """
    if isinstance(value, ArrayFunction):
        return {'array': value.record()}
    if isinstance(value, tuple):
        return {'tuple': [_encode(v) for v in value]}
    if isinstance(value, slice):
        return {'slice': [value.start, value.stop, value.step]}
    if isinstance(value, types.FunctionType):
        return {'function': model_cache.function_record(value)}
    if isinstance(value, np.ndarray) and value.dtype.kind in 'biuf':
        return {'ndarray': [value.dtype.str, list(value.shape), value.ravel().tolist()]}
    if value is None or isinstance(value, (bool, int, float, str)):
        return {'value': value}
    raise model_cache.UncacheableError(f'a field of type {type(value).__name__}')


def _decode(data: Any) -> Any:
    ((tag, value),) = data.items()
    if tag == 'array':
        return ArrayFunction.from_record(value)
    if tag == 'tuple':
        return tuple(_decode(v) for v in value)
    if tag == 'slice':
        return slice(*value)
    if tag == 'function':
        return model_cache.restore_function(value)
    if tag == 'ndarray':
        dtype, shape, flat = value
        return np.array(flat, dtype=np.dtype(dtype)).reshape(shape)
    if tag == 'value' and (value is None or isinstance(value, (bool, int, float, str))):
        return value
    raise ValueError(f'unknown tag {tag!r}')


def _lambdify(args, expressions: list, modules) -> Callable:
    """:func:`codegen.lambdify` as every compiled function of a model is made (its source is
    cached)."""
    from . import codegen

    return codegen.lambdify(args, expressions, modules=modules, cse=modules == 'numpy')


def derive_flow_model(system: System, free_terminal_time: bool, columns: tuple[int, ...]
                      ) -> FlowModel:
    """Derive and compile the flowed system's ``w``, its derivatives and ``F_bar`` (S1-S2)."""
    import sympy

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
    f_slip = f_true + Fc_true * sympy.Matrix(c)
    states = list(system.symbols)
    return FlowModel(
        system=system,
        free_terminal_time=free_terminal_time,
        names=names,
        n_penalised=n_pen,
        control_slice=slice(n_pen, n_pen + m),
        drift=_with_derivatives(list(h), (len(x),), x),
        fbar_terms=_with_derivatives(list(fbar), fbar.shape, x),
        **_closed_form(fbar, h, x, ((states, u, list(f_true)), (states, u + c, list(f_slip)))),
        dynamics=_lambdify([states, u], list(f_true), ['math', 'numpy']),
        slip_dynamics=_lambdify([states, u + c], list(f_slip), ['math', 'numpy']),
    )


SYMBOLIC_INVERSE_ENTRIES = 1
"""F_bar is inverted symbolically when its entries depend on at most this many of the system's
states per row, on average (each state an entry depends on counts, the free-time augmentation's
a does not: constant F_bar, a column whose entries each depend on one state, and its
augmentation F a). Beyond that the inverse's expressions and their second derivatives grow
too fast (bench/bench_derivation.py: one column whose entries all depend on every state took
34 s at n = 8 in closed form, 1.3 s without)."""


def _closed_form(fbar: sympy.Matrix, h: sympy.Matrix, x: list[sympy.Symbol], paths: tuple
                 ) -> dict:
    """``closed_form``: ``F_bar^{-1}``, ``w``, ``(w, dw/dz)`` and ``(w, dw/dz, d2w/dz2)`` from
    the symbolic inverse, and ``kernel_source``, the C source of the same and of the ``paths``'
    dynamics (see :func:`kernels.kernel_source`); none of them (see above).

    The inverse is ``LUsolve`` of the identity, what ``inv(method='LU')`` computes, without its
    invertibility check (a ``simplify`` of the determinant, which imports sympy.physics, 0.1 s):
    a singular F_bar shows as a zero pivot here or numerically on the curve (the planner checks).
    """
    import sympy

    from . import codegen

    dim = len(x)
    varying = sum(1 for e in fbar for xi in e.free_symbols if not xi.name.startswith(_INTERNAL))
    if varying > SYMBOLIC_INVERSE_ENTRIES * dim:
        return {}
    v = [sympy.Symbol(f'{_INTERNAL}v{i}', real=True) for i in range(dim)]
    z = x + v
    inverse = fbar.LUsolve(sympy.eye(dim))
    w = inverse * (sympy.Matrix(v) - h)
    jac = w.jacobian(z)
    hess = [jac[i, :].jacobian(z) for i in range(dim)]
    first = [codegen.almost_everywhere(e) for e in [*w, *jac]]  # w, then dw/dz
    second = [codegen.almost_everywhere(e) for H in hess for e in H]
    return {'closed_form': (
        ArrayFunction(list(inverse), (dim, dim), x),
        ArrayFunction(list(w), (dim,), z),
        ArrayFunction(first, (len(first),), z),
        # w, dw/dz and d2w/dz2 in one function: one call, their common subexpressions once
        ArrayFunction(first + second, (len(first) + 4 * dim**3,), z),
    ), 'kernel_source': None if model_cache.cache_dir() is None else kernels.kernel_source(
        first[:dim], first[dim:], second, z, *paths)}
    # (with the cache off there is no folder to compile a kernel into: no source either)


def _gradient(expr: sympy.Expr, x: list[sympy.Symbol]) -> list[sympy.Expr]:
    """The derivatives of ``expr`` in each of ``x``; those it does not depend on are 0 at once
    (a dense system's Hessians are mostly zero entries, and sympy's diff has a cost per call)."""
    import sympy

    depends = expr.free_symbols if expr != 0 else set()
    return [sympy.diff(expr, xi) if xi in depends else sympy.S.Zero for xi in x]


def _with_derivatives(entries: list[sympy.Expr], shape: tuple[int, ...], x: list[sympy.Symbol]
                      ) -> tuple[ArrayFunction, ArrayFunction, ArrayFunction]:
    """Entries (a flattened array of ``shape``) and their first and second derivatives in x."""
    import sympy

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
