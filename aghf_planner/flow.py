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

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.integrate import BDF, Radau
from scipy.sparse.linalg import splu

from .model import FlowModel

SnapshotCallback = Callable[[float, float, np.ndarray], None]
CancelCheck = Callable[[], bool]

INTEGRATORS = {'BDF': BDF, 'Radau': Radau}


class FlowForm(str, enum.Enum):
    """Which right-hand side the flow evolves; both have the same steady states."""

    PLAIN = 'plain'
    PRECONDITIONED = 'preconditioned'


class FlowStatus(enum.IntEnum):
    """How the flow ended: 0 settled, positive stopped early, negative failed."""

    SETTLED = 0
    MAX_S_REACHED = 1
    CANCELLED = 2
    TIMEOUT = 3
    DIVERGED = -3
    SINGULAR = -2


@dataclass(frozen=True)
class FlowOptions:
    """Settings of the flow (S3) and of the Newton polish; defaults documented in the README."""

    penalty: float = 1000.0
    s_max: float = 1.0
    form: FlowForm = FlowForm.PLAIN
    integrator: str = 'BDF'
    rtol: float = 1e-4
    atol: float = 1e-6
    settle_tol: float = 1.0
    polish: bool = True
    polish_tol: float = 1e-8
    polish_max_iter: int = 50
    snapshot_s: tuple[float, ...] = ()


@dataclass(frozen=True)
class FlowResult:
    """The curve at the end of the flow, the action along it, and how it ended."""

    status: FlowStatus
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
    extras: dict = field(default_factory=dict)


class _Stop(Exception):
    """Raised inside the integrator's callbacks to end the flow with a status."""

    def __init__(self, status: FlowStatus, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


class Discretization:
    """The discrete action ``A_h`` on a fixed grid, with its gradient and sparse Hessian."""

    def __init__(self, model: FlowModel, grid: np.ndarray, fixed: np.ndarray, penalty: float):
        self.model = model
        self.grid = np.asarray(grid, dtype=float)
        self.N = len(self.grid)
        self.n = model.n
        self.dt = np.diff(self.grid)
        self.fixed = np.asarray(fixed, dtype=bool).reshape(self.N, self.n)
        self.free = ~self.fixed.ravel()
        self.d = model.weights(penalty)
        mass = np.zeros(self.N)
        mass[:-1] += self.dt / 2
        mass[1:] += self.dt / 2
        self.mass = mass
        self._inv_mass = np.repeat(1.0 / mass, self.n)
        self._pattern = self._block_pattern()

    def _block_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices of the block-tridiagonal Hessian, in assembly order."""
        n, K = self.n, self.N - 1
        rows, cols = [], []
        ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing='ij')
        for a, b in ((0, 0), (0, 1), (1, 0), (1, 1)):
            base_r = (np.arange(K) + a)[:, None, None] * n
            base_c = (np.arange(K) + b)[:, None, None] * n
            rows.append((base_r + ii).ravel())
            cols.append((base_c + jj).ravel())
        return np.concatenate(rows), np.concatenate(cols)

    def midpoints(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Midpoint states and slopes of every interval: the Lagrangian's arguments."""
        return (X[:-1] + X[1:]) / 2, np.diff(X, axis=0) / self.dt[:, None]

    def residual(self, X: np.ndarray) -> np.ndarray:
        """``w`` on every interval, shape (N-1, n)."""
        xb, v = self.midpoints(X)
        return self.model.residual(*xb.T, *v.T)

    def action(self, X: np.ndarray) -> float:
        """The discrete action ``A_h(X)``."""
        w = self.residual(X)
        return float(np.sum(self.dt * (w**2 @ self.d)))

    def gradient(self, X: np.ndarray, with_hessian: bool = False):
        """``grad A_h`` as an (N, n) array, and optionally the sparse Hessian."""
        xb, v = self.midpoints(X)
        cols = (*xb.T, *v.T)
        w = self.model.residual(*cols)
        J = self.model.residual_jacobian(*cols)
        dw = w * self.d
        gL = 2 * np.einsum('ki,kij->kj', dw, J)
        n = self.n
        gx, gv = gL[:, :n], gL[:, n:]
        half = 0.5 * self.dt[:, None] * gx
        g = np.zeros((self.N, n))
        g[:-1] += half - gv
        g[1:] += half + gv
        if not with_hessian:
            return g
        S = self.model.residual_hessian(*cols)
        HL = 2 * (np.einsum('kia,ki,kib->kab', J, self.d[None, :] + 0 * w, J)
                  + np.einsum('ki,kiab->kab', dw, S))
        Hxx, Hxv = HL[:, :n, :n], HL[:, :n, n:]
        Hvx, Hvv = HL[:, n:, :n], HL[:, n:, n:]
        dt = self.dt[:, None, None]
        blocks = []
        for sa, sb in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
            blk = dt * 0.25 * Hxx + 0.5 * (sb * Hxv + sa * Hvx) + (sa * sb / dt) * Hvv
            blocks.append(blk.ravel())
        size = self.N * n
        H = sp.csc_matrix(
            (np.concatenate(blocks), self._pattern), shape=(size, size)
        )
        return g, H

    def rhs_matrix(self, X: np.ndarray, form: FlowForm) -> sp.spmatrix | None:
        """The preconditioner P M^{-1} as a sparse block-diagonal matrix (None for plain)."""
        if form is FlowForm.PLAIN:
            return None
        Fb = self.model.fbar(*X.T)
        Ginv = np.einsum('kij,j,klj->kil', Fb, 1.0 / self.d, Fb)
        for k in (0, self.N - 1):
            free = ~self.fixed[k]
            if free.all() or not free.any():
                continue
            G = np.linalg.inv(Ginv[k])
            sub = np.zeros((self.n, self.n))
            sub[np.ix_(free, free)] = np.linalg.inv(G[np.ix_(free, free)])
            Ginv[k] = sub
        Ginv /= self.mass[:, None, None]
        return sp.block_diag(list(Ginv), format='csc')


def integrate_flow(
    disc: Discretization,
    X0: np.ndarray,
    options: FlowOptions,
    *,
    on_snapshot: SnapshotCallback | None = None,
    should_stop: CancelCheck | None = None,
    deadline: float | None = None,
) -> FlowResult:
    """Evolve the curve ``X0`` (N x n) by the heat flow until it settles, then polish it.

    ``on_snapshot(s, action, X)`` is called at ``s = 0``, at each of ``options.snapshot_s``
    reached, and at the end. ``should_stop()`` and the wall-clock ``deadline`` (a
    ``time.monotonic()`` value) are checked at every step of the integrator.
    """
    shape = X0.shape
    free = disc.free
    counters = {'rhs': 0, 'jac': 0}
    form = FlowForm(options.form)

    def check() -> None:
        if should_stop is not None and should_stop():
            raise _Stop(FlowStatus.CANCELLED, 'cancelled during the flow')
        if deadline is not None and time.monotonic() > deadline:
            raise _Stop(FlowStatus.TIMEOUT, 'the time limit ran out during the flow')

    def fun(_s: float, y: np.ndarray) -> np.ndarray:
        counters['rhs'] += 1
        X = y.reshape(shape)
        g = disc.gradient(X).ravel()
        if form is FlowForm.PLAIN:
            f = -g * disc._inv_mass
        else:
            f = -(disc.rhs_matrix(X, form) @ g)
        f[~free] = 0.0
        return f

    def jac(_s: float, y: np.ndarray) -> sp.spmatrix:
        counters['jac'] += 1
        X = y.reshape(shape)
        _, H = disc.gradient(X, with_hessian=True)
        P = disc.rhs_matrix(X, form)
        J = -(sp.diags(disc._inv_mass) @ H) if P is None else -(P @ H)
        return sp.diags(free.astype(float)) @ J

    y = X0.ravel().astype(float).copy()
    history = [(0.0, disc.action(X0))]
    pending = sorted(s for s in options.snapshot_s if 0 < s <= options.s_max)
    if on_snapshot is not None:
        on_snapshot(0.0, history[0][1], X0.copy())
    status, message = FlowStatus.MAX_S_REACHED, f'reached s_max = {options.s_max:g} before settling'
    steps = 0
    try:
        solver = INTEGRATORS[options.integrator](
            fun, 0.0, y, options.s_max, rtol=options.rtol, atol=options.atol, jac=jac
        )
        while solver.status == 'running':
            check()
            s_old, y_old = solver.t, solver.y.copy()
            solver.step()
            steps += 1
            if solver.status == 'failed' or not np.all(np.isfinite(solver.y)):
                raise _Stop(FlowStatus.DIVERGED, f'the flow diverged at s = {solver.t:.3g}')
            a_new = disc.action(solver.y.reshape(shape))
            if not np.isfinite(a_new) or a_new > 1e12 * max(history[0][1], 1.0):
                raise _Stop(FlowStatus.DIVERGED, f'the action blew up at s = {solver.t:.3g}')
            history.append((solver.t, a_new))
            if pending and on_snapshot is not None and pending[0] <= solver.t:
                dense = solver.dense_output()
                while pending and pending[0] <= solver.t:
                    s_snap = pending.pop(0)
                    X_snap = dense(s_snap).reshape(shape)
                    on_snapshot(s_snap, disc.action(X_snap), X_snap)
            if _settled(solver.y - y_old, solver.t - s_old, options.settle_tol):
                status, message = FlowStatus.SETTLED, f'the action settled at s = {solver.t:.3g}'
                break
        y = solver.y
    except _Stop as stop:
        status, message = stop.status, stop.message
        y = solver.y if 'solver' in locals() else y
    except (np.linalg.LinAlgError, RuntimeError, ValueError) as exc:
        status, message = FlowStatus.DIVERGED, f'the flow failed: {exc}'
    X = y.reshape(shape).copy()
    polish_iter = 0
    if options.polish and status in (FlowStatus.SETTLED, FlowStatus.MAX_S_REACHED):
        X, polish_iter, converged, note = newton_polish(
            disc, X, options, check, history[-1][0]
        )
        if converged and status is FlowStatus.MAX_S_REACHED:
            status, message = FlowStatus.SETTLED, 'the Newton polish reached the steady state'
        message += note
    g = disc.gradient(X) if np.all(np.isfinite(X)) else np.full(shape, np.nan)
    residual = float(np.max(np.abs((g.ravel() * disc._inv_mass)[free]), initial=0.0))
    action = disc.action(X) if np.all(np.isfinite(X)) else float('nan')
    s_final = history[-1][0]
    if on_snapshot is not None and np.isfinite(action):
        on_snapshot(s_final, action, X.copy())
    return FlowResult(
        status=status,
        message=message,
        curve=X,
        s_final=s_final,
        action=action,
        action_history=np.array(history),
        steps=steps,
        rhs_evaluations=counters['rhs'],
        jacobian_evaluations=counters['jac'],
        polish_iterations=polish_iter,
        residual=residual,
    )


def _settled(dy: np.ndarray, ds: float, tol: float) -> bool:
    """True when the curve's speed in s, ``max |X_s|`` over the last step, is below ``tol``.

    The speed (not the action's decrease) is the test because the action has plateaus at small
    s, before the slow modes start to move, where it hardly changes but the curve still does.
    """
    return ds > 0 and float(np.max(np.abs(dy))) / ds < tol


def newton_polish(
    disc: Discretization,
    X: np.ndarray,
    options: FlowOptions,
    check: Callable[[], None],
    s_reached: float,
) -> tuple[np.ndarray, int, bool, str]:
    """Newton's method on the discrete Euler-Lagrange equations ``grad A_h = 0``.

    Damped as ``(H + mu M) dX = -grad A_h``, an implicit-Euler step of the flow of length
    ``1/mu``, starting from ``mu = 1/s_reached``; ``mu`` follows the ratio of actual to predicted
    decrease of the action (a trust region), so the iterates follow the flow into the same local
    minimum and end with Newton's quadratic convergence. Returns the curve, the iterations,
    whether it converged, and a note for the message.
    """
    free = disc.free
    keep = sp.diags(free.astype(float))
    fixed_rows = sp.diags((~free).astype(float))
    mass = sp.diags(1.0 / disc._inv_mass)
    A = disc.action(X)
    mu = 1.0 / max(s_reached, 1e-6)
    scale = max(1.0, float(np.max(np.abs(X))))
    for it in range(1, options.polish_max_iter + 1):
        check()
        g, H = disc.gradient(X, with_hessian=True)
        g = g.ravel() * free
        K = (keep @ (H + mu * mass) @ keep + fixed_rows).tocsc()
        try:
            step = -splu(K).solve(g)
        except RuntimeError:
            step = np.full(g.shape, np.nan)
        if not np.all(np.isfinite(step)):
            mu = max(10 * mu, 1e-2)
            continue
        X_new = X + step.reshape(X.shape)
        A_new = disc.action(X_new)
        predicted = g @ step + 0.5 * step @ (H @ step)
        if not np.isfinite(A_new):
            rho = -1.0
        elif -predicted < 1e-12 * (1.0 + abs(A)):
            rho = 1.0 if A_new <= A + 1e-10 * (1.0 + abs(A)) else -1.0  # round-off level
        else:
            rho = (A_new - A) / predicted
        if rho > 0.1:
            X, A = X_new, A_new
            if np.max(np.abs(step)) < options.polish_tol * scale:
                return X, it, True, f' (Newton polish: {it} iterations)'
        if rho > 0.75:
            mu = 0.0 if mu < 1e-4 else mu / 10
        elif rho < 0.25:
            mu = max(4 * mu, 1e-2)
            if mu > 1e12:
                return X, it, False, '; the Newton polish stalled'
    return X, options.polish_max_iter, False, '; the Newton polish did not converge'
