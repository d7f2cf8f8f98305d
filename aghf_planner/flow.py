"""Step S3: the affine geometric heat flow, by the method of lines, to its steady state.

The curve lives on N nodes in t. The action is discretised by the midpoint rule,
``A_h(X) = sum_k dt_k L((x_k + x_{k+1})/2, (x_{k+1} - x_k)/dt_k)``, and the flow is its gradient
flow, ``X_s = -P M^{-1} grad A_h(X)``, with M the lumped mass (node weights) and P either the
identity (the plain Euler-Lagrange residual, as the authors' public code evolves) or G(x)^{-1}
(the paper's preconditioned AGHF). Free boundary components are ordinary unknowns: their rows of
``grad A_h`` are the discrete natural boundary conditions ``dL/dx_t = 0``. The Jacobian is the
block-tridiagonal Hessian of ``A_h``, assembled analytically and handed to scipy's BDF as a
sparse matrix. A steady state solves the discrete Euler-Lagrange equations ``grad A_h = 0``,
which the optional Newton polish solves to machine precision from the flowed curve.
"""

from __future__ import annotations

import copy
import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .model import FlowModel
from .obstacles import LagrangianTerm
from .settings import FlowForm, SolverSettings
from .status import PlanStatus

SnapshotCallback = Callable[[float, float, np.ndarray], None]
CancelCheck = Callable[[], bool]



@functools.cache
def _lapack():
    """scipy's LAPACK wrappers, imported on first use: with a compiled kernel a plan by the
    coarse-to-fine path never needs them (scipy.linalg takes 0.1-0.2 s to import)."""
    from scipy.linalg import lapack

    return lapack


def integrator(name: str):
    """scipy's stiff integrator class of ``name`` (settings.INTEGRATOR_NAMES); scipy.integrate
    is imported here, on the first full flow, since the coarse-to-fine path never needs it."""
    from scipy.integrate import BDF, Radau

    return {'BDF': BDF, 'Radau': Radau}[name]


@dataclass(frozen=True)
class FlowResult:
    """The curve at the end of the flow, the action along it, and how it ended."""

    status: PlanStatus
    message: str
    curve: np.ndarray
    s_final: float
    action: float
    action_history: np.ndarray
    steps: int
    rhs_evaluations: int
    jacobian_evaluations: int
    polish_iterations: int
    residual: float
    polish_restarts: int = 0
    runaway: bool = False
    banded_factorisations: int = 0


class _Stop(Exception):
    """Raised inside the integrator's callbacks to end the flow with a status."""

    def __init__(self, status: PlanStatus, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


@functools.lru_cache(maxsize=16)
def _to_midpoint_and_slope(dt_bytes: bytes, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per interval, ``sqrt(dt_k) B_k`` with ``B_k: (x_k, x_{k+1}) -> (midpoint, slope)``, and
    its transpose: an interval's Hessian of ``dt_k L`` is ``B_k^T (d2L/dz2) B_k dt_k``."""
    dt = np.frombuffer(dt_bytes)[:, None, None]
    eye = np.eye(n)
    B = np.empty((len(dt), 2 * n, 2 * n))
    B[:, :n, :n] = B[:, :n, n:] = 0.5 * eye
    B[:, n:, :n], B[:, n:, n:] = -eye / dt, eye / dt
    B *= np.sqrt(dt)
    return _frozen(B), _frozen(B.transpose(0, 2, 1).copy())


@functools.lru_cache(maxsize=16)
def _pair_pattern(N: int, n: int) -> tuple[np.ndarray, ...]:
    """Row and column of every entry of the intervals' (2n, 2n) Hessian blocks, in their order;
    and the flat positions in gbtrf storage of the even intervals' entries, then the odd ones'
    (the even and the odd intervals' blocks do not overlap, so each parity is one scatter)."""
    n2, K, bw = 2 * n, N - 1, 2 * n - 1
    ii, jj = np.meshgrid(np.arange(n2), np.arange(n2), indexing='ij')
    base = np.arange(K)[:, None, None] * n
    rows, cols = (base + ii).reshape(K, -1), (base + jj).reshape(K, -1)
    flat = (2 * bw + rows - cols) * (N * n) + cols
    return tuple(_frozen(a) for a in (rows.ravel(), cols.ravel(), flat[0::2].ravel(),
                                      flat[1::2].ravel()))


@functools.lru_cache(maxsize=16)
def _kept_entries(N: int, n: int, free_bytes: bytes) -> tuple[np.ndarray, np.ndarray]:
    """1 for the entries of the even intervals' Hessian blocks (then the odd ones') in a free
    row and a free column, else 0 (held entries become identity rows and columns)."""
    free = np.frombuffer(free_bytes, dtype=bool)
    rows, cols = _pair_pattern(N, n)[:2]
    keep = (free[rows] & free[cols]).astype(float).reshape(N - 1, -1)
    return _frozen(keep[0::2].ravel()), _frozen(keep[1::2].ravel())


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only: the cached patterns are shared by every discretisation."""
    a.flags.writeable = False
    return a


class Discretization:
    """The discrete action ``A_h`` on a fixed grid, with its gradient and sparse Hessian."""

    def __init__(self, model: FlowModel, grid: np.ndarray, fixed: np.ndarray, penalty: float,
                 terms: Sequence[LagrangianTerm] = ()):
        self.model = model
        self.terms = tuple(terms)  # extra costs at the midpoints (obstacles, control bounds)
        self.grid = np.asarray(grid, dtype=float)
        self.N = len(self.grid)
        self.n = model.n
        self.dt = np.diff(self.grid)
        self._inv_dt = (1.0 / self.dt)[:, None]
        self._half_dt = 0.5 * self.dt[:, None]
        self.fixed = np.asarray(fixed, dtype=bool).reshape(self.N, self.n)
        self.free = ~self.fixed.ravel()
        self._free_float, self._fixed_float = _frozen(self.free * 1.0), _frozen(~self.free * 1.0)
        self.d = model.weights(penalty)
        # The augmented-Lagrangian target of w on every interval: the action penalises
        # w - shift, so a multiplier update (shift -= w on the penalised components) drives the
        # dynamics defect to zero at a moderate penalty (see planner.refine).
        self.shift = np.zeros((self.N - 1, self.n))
        mass = np.zeros(self.N)
        mass[:-1] += self.dt / 2
        mass[1:] += self.dt / 2
        self.mass = mass
        self._to_z, self._to_z_T = _to_midpoint_and_slope(self.dt.tobytes(), self.n)
        rows, cols, flat_even, flat_odd = _pair_pattern(self.N, self.n)
        self._pattern = rows, cols
        self._banded_index = flat_even, flat_odd, *_kept_entries(self.N, self.n,
                                                                 self.free.tobytes())
        # The compiled action, gradient and Hessian (None: numpy), for a curve without terms.
        self.kernel = model.kernel

    def copy(self) -> Discretization:
        """A copy whose weights and multipliers can change without touching this one."""
        new = copy.copy(self)
        new.d, new.shift = self.d.copy(), self.shift.copy()
        return new

    def midpoints(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Midpoint states and slopes of every interval: the Lagrangian's arguments."""
        a, b = X[:-1], X[1:]
        return (a + b) * 0.5, (b - a) * self._inv_dt

    def residual(self, X: np.ndarray) -> np.ndarray:
        """``w`` on every interval, shape (N-1, n)."""
        xb, v = self.midpoints(X)
        return self.model.residual(xb, v)

    def action(self, X: np.ndarray) -> float:
        """The discrete action ``A_h(X)``."""
        if self.kernel is not None and not self.terms:
            return self.kernel.action(X, self.dt, self.d, self.shift)
        xb, v = self.midpoints(X)
        w = self.model.residual(xb, v)
        cost = (w - self.shift) ** 2 @ self.d
        for term in self.terms:  # the extra costs see the raw w
            cost = cost + term.value(xb, w)
        return float(self.dt @ cost)

    def true_time(self, X: np.ndarray) -> np.ndarray:
        """True time at the nodes of curve ``X``: the grid, or ``int a^2 dt`` for free T."""
        if not self.model.free_terminal_time:
            return self.grid - self.grid[0]
        a = X[:, self.model.scale_index]
        return np.concatenate([[0.0], np.cumsum(self.dt * ((a[:-1] + a[1:]) / 2) ** 2)])

    def defect(self, X: np.ndarray) -> np.ndarray:
        """The penalised components of w per interval (N-1, n_penalised): zero where the curve
        obeys the dynamics."""
        return self.residual(X)[:, : self.model.n_penalised]

    def gradient(self, X: np.ndarray, with_hessian: bool = False):
        """``grad A_h`` as an (N, n) array; with the Hessian's blocks when asked.

        The blocks, shape (N-1, 2n, 2n), are the Hessians of each interval's term of ``A_h`` in
        ``(x_k, x_{k+1})``: overlapping on the diagonal, they add up to the block-tridiagonal
        Hessian.
        """
        if self.kernel is not None and not self.terms:
            g, blocks = self.kernel.gradient(X, self.dt, self.d, self.shift, with_hessian)
            return (g, blocks) if with_hessian else g
        xb, v = self.midpoints(X)
        n = self.n
        w, J, S = self.model.residual_derivatives(xb, v, 2 if with_hessian else 1)
        d2 = 2 * self.d  # the action's factor 2, folded into the weights once
        dw2 = (w - self.shift) * d2
        gL = np.matmul(dw2[:, None, :], J)[:, 0, :]
        extra = [t.derivatives(xb, w, J, S, 2 if with_hessian else 1) for t in self.terms]
        for gz, _ in extra:
            gL = gL + gz
        gv = gL[:, n:]
        half = self._half_dt * gL[:, :n]
        g = np.zeros((self.N, n))
        g[:-1] = half - gv
        g[1:] += half + gv
        if not with_hessian:
            return g
        K = len(dw2)
        HL = np.matmul(J.transpose(0, 2, 1) * d2, J)
        HL += np.matmul(dw2[:, None, :], S.reshape(K, n, -1)).reshape(K, 2 * n, 2 * n)
        for _, Hz in extra:
            HL = HL + Hz
        return g, np.matmul(self._to_z_T, np.matmul(HL, self._to_z))

    def row_scaling(self, X: np.ndarray, form: FlowForm) -> np.ndarray:
        """The flow's ``P M^{-1}`` per node, (N, n, n), with the rows of held entries zeroed.

        ``X_s = -P M^{-1} grad A_h``: P is the identity for the plain form and ``G(x)^{-1}``
        for the preconditioned one (restricted to the free components at a boundary node).
        """
        free = ~self.fixed
        if form is FlowForm.PLAIN:
            R = np.zeros((self.N, self.n, self.n))
            idx = np.arange(self.n)
            R[:, idx, idx] = free / self.mass[:, None]
            return R
        Fb = self.model.fbar(*X.T)
        R = np.matmul(Fb / self.d, Fb.transpose(0, 2, 1))
        for k in (0, self.N - 1):
            f = free[k]
            if f.all():
                continue
            sub = np.zeros((self.n, self.n))
            if f.any():
                G = np.linalg.inv(R[k])
                sub[np.ix_(f, f)] = np.linalg.inv(G[np.ix_(f, f)])
            R[k] = sub
        return R / self.mass[:, None, None]

    def sparse(self, blocks: np.ndarray, R: np.ndarray | None = None):
        """The block-tridiagonal matrix ``R H`` as CSC (R block diagonal, per node)."""
        if R is not None:
            n = self.n
            blocks = np.concatenate([np.matmul(R[:-1], blocks[:, :n]),
                                     np.matmul(R[1:], blocks[:, n:])], axis=1)
        size = self.N * self.n
        from scipy.sparse import csc_matrix  # only scipy's flow takes a sparse Jacobian

        return csc_matrix((blocks.ravel(), self._pattern), shape=(size, size))

    def banded(self, blocks: np.ndarray, shift: np.ndarray) -> np.ndarray:
        """``H + diag(shift)`` restricted to the free entries, in LAPACK banded storage.

        Rows and columns of held entries become identity rows, so the solution keeps them.
        """
        flat_even, flat_odd, keep_even, keep_odd = self._banded_index
        ab = np.zeros((3 * self.bandwidth + 1, self.N * self.n))
        out = ab.ravel()
        out[flat_even] = blocks[0::2].ravel() * keep_even
        out[flat_odd] += blocks[1::2].ravel() * keep_odd
        ab[2 * self.bandwidth] += shift * self._free_float + self._fixed_float
        return ab

    def solve(self, blocks: np.ndarray, shift: np.ndarray, g: np.ndarray) -> np.ndarray:
        """``x`` with ``(H + diag(shift)) x = g`` on the free entries, ``g`` on the held ones:
        the kernel's banded solve, else LAPACK's (:class:`BandedLU`) on :meth:`banded`."""
        if self.kernel is not None:
            return self.kernel.solve(blocks, self._free_float, shift, g)
        lu = BandedLU(self.bandwidth)
        return lu.solve(lu.factor_symmetric(self.banded(blocks, shift)), g)

    @property
    def bandwidth(self) -> int:
        """Lower (= upper) bandwidth of the node-major Hessian."""
        return 2 * self.n - 1


def install_banded_lu(solver, banded: BandedLU) -> bool:
    """Put ``banded`` in place of SuperLU in scipy's BDF (its ``lu``/``solve_lu`` attributes,
    scipy's own hook for sparse Jacobians); False, and scipy's own LU kept, when the solver is
    not BDF or has no such attributes (another scipy version)."""
    if not isinstance(solver, integrator('BDF')) or not all(
            callable(getattr(solver, name, None)) for name in ('lu', 'solve_lu')):
        return False
    solver.lu, solver.solve_lu = banded.factor, banded.solve
    return True


class BandedLU:
    """LU factorisation of banded matrices by LAPACK's gbtrf/gbtrs (Cholesky when symmetric
    positive definite).

    Cheaper than SuperLU for the narrow block-tridiagonal systems here; installed into
    scipy's BDF (whose sparse path would call splu) and used by the Newton polish.
    """

    def __init__(self, bandwidth: int):
        self.k = bandwidth
        self.factorisations = 0

    def factor_banded(self, ab: np.ndarray):
        """Factor a matrix given in gbtrf storage (2k extra rows on top)."""
        self.factorisations += 1
        lu, piv, info = _lapack().dgbtrf(ab, self.k, self.k, overwrite_ab=True)
        if info < 0:
            raise ValueError(f'gbtrf: illegal argument {-info}')
        return lu, piv

    def factor(self, A):
        """Factor a sparse matrix whose entries lie within the band."""
        coo = A.tocoo()
        k = self.k
        ab = np.zeros((3 * k + 1, A.shape[0]))
        ab[2 * k + coo.row - coo.col, coo.col] = coo.data
        return self.factor_banded(ab)

    def factor_symmetric(self, ab: np.ndarray):
        """Factor a symmetric matrix in gbtrf storage: Cholesky (pbtrf, on the lower band, a
        quarter of LU's work) when it is positive definite, else LU."""
        chol, info = _lapack().dpbtrf(ab[2 * self.k:], lower=1)
        if info == 0:
            self.factorisations += 1
            return chol, None
        return self.factor_banded(ab)

    def solve(self, factors, b: np.ndarray) -> np.ndarray:
        """Solve with the factors of :meth:`factor`, :meth:`factor_banded` or
        :meth:`factor_symmetric`."""
        lu, piv = factors
        if piv is None:
            return _lapack().dpbtrs(lu, b, lower=1)[0]
        x, info = _lapack().dgbtrs(lu, self.k, self.k, b, piv)
        return x


def integrate_flow(
    disc: Discretization,
    X0: np.ndarray,
    options: SolverSettings,
    *,
    snapshot_s: tuple[float, ...] = (),
    on_snapshot: SnapshotCallback | None = None,
    should_stop: CancelCheck | None = None,
    deadline: float | None = None,
) -> FlowResult:
    """Evolve the curve ``X0`` (N x n) by the heat flow until it settles, then polish it.

    The flow runs until the curve's speed ``max |X_s|`` drops below ``settle_tol``; the Newton
    polish then solves the steady state. Should the polish not converge, the flow resumes with
    a ten times tighter ``settle_tol`` from where it was, until ``s_max``.
    ``on_snapshot(s, action, X)`` is called at ``s = 0``, at each of ``snapshot_s`` reached and
    at the end; ``should_stop()`` and the wall-clock ``deadline`` (a ``time.monotonic()``
    value) are checked at every step of the integrator and of the polish.
    """
    run = _FlowRun(disc, options, snapshot_s, on_snapshot, should_stop, deadline)
    X = X0.astype(float).copy()
    run.history.append((0.0, disc.action(X)))
    if on_snapshot is not None:
        on_snapshot(0.0, run.history[0][1], X.copy())
    try:
        X, status, message = run.settle_and_polish(X)
    except _Stop as stop:
        status, message, X = stop.status, stop.message, run.last
    except (np.linalg.LinAlgError, RuntimeError, ValueError) as exc:
        status, message, X = PlanStatus.DIVERGED, f'the flow failed: {exc}', run.last
    finite = bool(np.all(np.isfinite(X)))
    g = disc.gradient(X) if finite else np.full(X.shape, np.nan)
    residual = float(np.max(np.abs(g.ravel() * run.inv_mass), initial=0.0))
    action = disc.action(X) if finite else float('nan')
    s_final = run.history[-1][0]
    if on_snapshot is not None and finite and np.isfinite(action):
        on_snapshot(s_final, action, X.copy())
    return FlowResult(
        status=status,
        message=message,
        curve=X,
        s_final=s_final,
        action=action,
        action_history=np.array(run.history),
        steps=run.steps,
        rhs_evaluations=run.rhs_evaluations,
        jacobian_evaluations=run.jacobian_evaluations,
        polish_iterations=run.polish_iterations,
        residual=residual,
        polish_restarts=run.polish_restarts,
        runaway=run.runaway,
        banded_factorisations=run.banded_lu.factorisations,
    )


class _FlowRun:
    """The state of one flow: the integrator's right-hand side, Jacobian and bookkeeping."""

    def __init__(self, disc, options, snapshot_s, on_snapshot, should_stop, deadline):
        self.disc = disc
        self.options = options
        self.form = FlowForm(options.form)
        self.pending = sorted(s for s in snapshot_s if 0 < s <= options.s_max)
        self.on_snapshot = on_snapshot
        self.should_stop = should_stop
        self.deadline = deadline
        self.history: list[tuple[float, float]] = []
        self.steps = self.rhs_evaluations = self.jacobian_evaluations = 0
        self.polish_iterations = self.polish_restarts = 0
        self.runaway = False
        self.inv_mass = disc.free * np.repeat(1.0 / disc.mass, disc.n)
        self.plain_scaling = disc.row_scaling(np.zeros((disc.N, disc.n)), FlowForm.PLAIN)
        self.last: np.ndarray | None = None
        self.banded_lu = BandedLU(disc.bandwidth)

    def settle_and_polish(self, X: np.ndarray) -> tuple[np.ndarray, PlanStatus, str]:
        """Flow until settled, polish; on a failed polish flow on with a tighter settle_tol.

        Ends at a converged polish, at ``s_max``, or when a free terminal time runs away.
        """
        options, disc = self.options, self.disc
        s, tol = 0.0, options.settle_tol
        while True:
            X, s, settled = self.flow(X, s, tol)
            where = f'at s = {s:.3g}'
            if not options.polish:
                return X, (PlanStatus.CONVERGED if settled else PlanStatus.MAX_S_REACHED), (
                    f'the flow settled {where}' if settled else
                    f'reached s_max = {options.s_max:g} before settling')
            X, its, converged = newton_polish(disc, X, options, self.check, s)
            self.polish_iterations += its
            if converged:
                return X, PlanStatus.CONVERGED, (
                    f'the flow settled {where}; Newton polish: {self.polish_iterations} '
                    'iterations')
            if not settled:
                return X, PlanStatus.MAX_S_REACHED, (
                    f'reached s_max = {options.s_max:g} and the Newton polish did not converge')
            if _running_away(disc, self.last, X):
                self.runaway = True
                return X, PlanStatus.MAX_S_REACHED, (
                    f'the terminal time runs away {where}: the flow heads to ever longer '
                    'motions of ever lower energy (no minimum in that direction)')
            self.polish_restarts += 1
            tol /= 10

    def check(self) -> None:
        """Raise :class:`_Stop` when the caller cancelled or the time limit ran out."""
        if self.should_stop is not None and self.should_stop():
            raise _Stop(PlanStatus.CANCELLED, 'cancelled during the flow')
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise _Stop(PlanStatus.TIMEOUT, 'the time limit ran out during the flow')

    def fun(self, _s: float, y: np.ndarray) -> np.ndarray:
        """``X_s = -P M^{-1} grad A_h(X)``, flattened; zero on held entries."""
        self.rhs_evaluations += 1
        self.check()  # also inside one long integrator step (many Newton iterations)
        X = y.reshape(self.disc.N, self.disc.n)
        g = self.disc.gradient(X)
        if self.form is FlowForm.PLAIN:
            return -(g.ravel() * self.inv_mass)
        return -np.matmul(self.disc.row_scaling(X, self.form), g[:, :, None]).ravel()

    def jac(self, _s: float, y: np.ndarray):
        """The Jacobian of :meth:`fun`: ``-P M^{-1} H`` (P frozen for the preconditioned form)."""
        self.jacobian_evaluations += 1
        self.check()
        X = y.reshape(self.disc.N, self.disc.n)
        _, blocks = self.disc.gradient(X, with_hessian=True)
        plain = self.form is FlowForm.PLAIN
        R = self.plain_scaling if plain else self.disc.row_scaling(X, self.form)
        return self.disc.sparse(blocks, -R)

    def flow(self, X: np.ndarray, s0: float, settle_tol: float) -> tuple[np.ndarray, float, bool]:
        """Integrate from ``(s0, X)`` until the speed is below ``settle_tol`` or ``s_max``."""
        disc, options = self.disc, self.options
        shape = X.shape
        self.last = X
        if s0 >= options.s_max:
            return X, s0, False
        solver = integrator(options.integrator)(
            self.fun, s0, X.ravel(), options.s_max, rtol=options.rtol, atol=options.atol,
            jac=self.jac,
        )
        install_banded_lu(solver, self.banded_lu)
        while solver.status == 'running':
            self.check()
            s_old, y_old = solver.t, solver.y.copy()
            solver.step()
            self.steps += 1
            if solver.status == 'failed' or not np.all(np.isfinite(solver.y)):
                raise _Stop(PlanStatus.DIVERGED, f'the flow diverged at s = {solver.t:.3g}: '
                            'try a smaller penalty, another initial curve or terminal_time')
            X_new = solver.y.reshape(shape)
            a_new = disc.action(X_new)
            if not np.isfinite(a_new) or a_new > 1e12 * max(self.history[0][1], 1.0):
                raise _Stop(PlanStatus.DIVERGED, f'the action blew up at s = {solver.t:.3g}: '
                            'try a smaller penalty, another initial curve or terminal_time')
            self.last = X_new.copy()
            self.history.append((solver.t, a_new))
            if self.pending and self.on_snapshot is not None and self.pending[0] <= solver.t:
                dense = solver.dense_output()
                while self.pending and self.pending[0] <= solver.t:
                    s_snap = self.pending.pop(0)
                    X_snap = dense(s_snap).reshape(shape)
                    self.on_snapshot(s_snap, disc.action(X_snap), X_snap)
            if _settled(solver.y - y_old, solver.t - s_old, settle_tol):
                return self.last, solver.t, True
        return self.last, solver.t, False


RUNAWAY_GROWTH = 1.1
"""A failed polish that lengthened the terminal time by this factor or more (with the action
falling) is heading to T -> infinity."""


def _running_away(disc: Discretization, settled: np.ndarray, polished: np.ndarray) -> bool:
    """True when a failed polish from the settled curve ran towards ever longer free time."""
    model = disc.model
    if not model.free_terminal_time or not np.all(np.isfinite(polished)):
        return False
    T0, T1 = (disc.true_time(X)[-1] for X in (settled, polished))
    return T1 > RUNAWAY_GROWTH * T0 and disc.action(polished) < disc.action(settled)


def _settled(dy: np.ndarray, ds: float, tol: float) -> bool:
    """True when the curve's speed in s, ``max |X_s|`` over the last step, is below ``tol``.

    The speed (not the action's decrease) is the test because the action has plateaus at small
    s, before the slow modes start to move, where it hardly changes but the curve still does.
    """
    return ds > 0 and float(np.max(np.abs(dy))) / ds < tol


def _decrease_ratio(A: float, A_new: float, predicted: float) -> float:
    """Actual over predicted decrease of the action (the trust region's measure of a step)."""
    if not np.isfinite(A_new):
        return -1.0
    if -predicted < 1e-12 * (1.0 + abs(A)):  # round-off level
        return 1.0 if A_new <= A + 1e-10 * (1.0 + abs(A)) else -1.0
    return (A_new - A) / predicted


def newton_polish(
    disc: Discretization,
    X: np.ndarray,
    options: SolverSettings,
    check: Callable[[], None],
    s_reached: float,
    growth: float = 10.0,
    max_iter: int | None = None,
    on_step: Callable[[float, np.ndarray, float], None] | None = None,
    tol: float | None = None,
) -> tuple[np.ndarray, int, bool]:
    """Newton's method on the discrete Euler-Lagrange equations ``grad A_h = 0``.

    Damped as ``(H + mu M) dX = -grad A_h``, an implicit-Euler step of the flow of length
    ``1/mu``, starting from ``mu = 1/s_reached``; ``mu`` follows the ratio of actual to predicted
    decrease of the action (a trust region), so the iterates follow the flow into the same local
    minimum and end with Newton's quadratic convergence. A step that fails is first halved along
    its direction (action evaluations only) before ``mu`` grows (a factorisation each). From the
    initial curve itself (a tiny ``s_reached``, a ``growth`` of the step of 2 a step) this is a
    pseudo-transient continuation: implicit-Euler steps of the flow of growing length.
    ``on_step(s, X, action)`` sees every accepted step; ``tol`` (relative to the curve's size)
    is ``options.polish_tol`` unless given. Returns the curve, the iterations and
    whether it converged.
    """
    free = disc.free
    mass = np.repeat(disc.mass, disc.n)
    A = disc.action(X)
    mu = 1.0 / max(s_reached, 1e-6)
    tol = (options.polish_tol if tol is None else tol) * max(1.0, float(np.max(np.abs(X))))
    fresh, last = True, np.inf
    max_iter = options.polish_max_iter if max_iter is None else max_iter
    for it in range(1, max_iter + 1):
        check()
        if fresh:  # a rejected step leaves X, so its gradient and Hessian, as they were
            g, blocks = disc.gradient(X, with_hessian=True)
            g = g.ravel() * free
        shift = mu * mass
        step = -disc.solve(blocks, shift, g)
        X_new, A_new, rho = _try_step(disc, X, A, g, step, shift)
        if rho is None:  # a step that is not finite: a shorter one
            mu, fresh = max(10 * mu, 1e-2), False
            continue
        fresh = rho > 0.1
        if fresh:
            size = float(np.max(np.abs(X_new - X)))
            X, A = X_new, A_new
            if on_step is not None:
                s_reached += 1.0 / mu if mu > 0 else np.inf
                on_step(s_reached, X, A)
            newton = mu < NEWTON_MU
            if size < tol or (newton and _next_step_below(size, last, tol)):
                return X, it, True
            last = size if newton else np.inf
        if rho > 0.75:
            mu = 0.0 if mu < NEWTON_MU else mu / growth
        elif rho < 0.25:
            mu = max(4 * mu, 1e-2)
            if mu > 1e12:
                return X, it, False
    return X, max_iter, False


NEWTON_MU = 1e-4
"""Below this damping a step is Newton's (mu then drops to 0)."""
LINE_SEARCH_HALVINGS = 2
"""A step whose decrease ratio is below 0.25 is halved up to this many times before the trust
region shrinks (each halving costs one action evaluation, a shrink one factorisation)."""


def _try_step(disc: Discretization, X: np.ndarray, A: float, g: np.ndarray, step: np.ndarray,
              shift: np.ndarray) -> tuple[np.ndarray, float, float | None]:
    """The trial curve along ``step``, its action and decrease ratio (full step, else halved);
    the ratio None when the step is not finite.

    The predicted decrease needs ``step^T H step``, which the linear system gives for free:
    ``(H + diag(shift)) step = -g``, so ``step^T H step = -g.step - step^T diag(shift) step``.
    """
    gs = float(g @ step)
    curvature = -gs - float((shift * step) @ step)
    if not np.isfinite(curvature):  # a non-finite entry of the step makes it so
        return X, A, None
    alpha, best = 1.0, None
    for _ in range(LINE_SEARCH_HALVINGS + 1):
        X_new = X + alpha * step.reshape(X.shape)
        A_new = disc.action(X_new)
        rho = _decrease_ratio(A, A_new, alpha * gs + 0.5 * alpha**2 * curvature)
        if best is None:
            best = (X_new, A_new, rho)
        if rho >= 0.25:
            return X_new, A_new, rho if alpha == 1.0 else min(rho, 0.5)
        alpha *= 0.5
    return best


def _next_step_below(size: float, last: float, tol: float) -> bool:
    """Whether Newton's quadratic convergence puts the next step below ``tol``: with
    ``e_{k+1} = C e_k^2`` and C from the last two steps, ``e_{k+1} = e_k^3 / e_{k-1}^2``."""
    return np.isfinite(last) and size < 0.1 * last and size**3 < tol * last**2
