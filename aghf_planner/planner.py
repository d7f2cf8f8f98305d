"""The front door: ``plan(problem) -> PlanResult``, steps S1-S4 end to end.

Like scipy's ``solve_ivp``, :func:`plan` takes options as keyword arguments and returns a result
with ``success``, ``status`` and ``message``; it never raises for bad input or a failed flow.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .errors import AghfError, ProblemError, SystemDefinitionError
from .extraction import extract, true_time
from .flow import CancelCheck, Discretization, integrate_flow
from .model import FlowModel, flow_model
from .problem import Problem, load_problem
from .result import PlanResult, PlanStatus, Snapshot
from .systems import complement_columns

log = logging.getLogger(__name__)

SINGULAR_CONDITION = 1e10


def snapshot_schedule(count: int, s_max: float) -> tuple[float, ...]:
    """``count`` values of s, log-spaced over six decades up to ``s_max`` (0 comes first)."""
    if count <= 1:
        return ()
    return tuple(np.logspace(np.log10(s_max) - 6, np.log10(s_max), count - 1))


def initial_curve(problem: Problem, model: FlowModel, grid: np.ndarray) -> np.ndarray:
    """The initial curve on the grid: the user's, else the straight line (plus tau, a)."""
    n = problem.system.n
    u = (grid - grid[0]) / (grid[-1] - grid[0])
    X = np.zeros((len(grid), model.n))
    start, goal = np.array(problem.start), np.array(problem.goal)
    if problem.initial_curve is None:
        X[:, :n] = start + u[:, None] * (goal - start)
    else:
        c = problem.initial_curve
        cu = (c.times - c.times[0]) / (c.times[-1] - c.times[0])
        for i in range(n):
            X[:, i] = np.interp(u, cu, c.states[:, i])
        X[0, :n] = np.where(problem.start_free, X[0, :n], start)
        X[-1, :n] = np.where(problem.goal_free, X[-1, :n], goal)
    if model.free_terminal_time:
        a_i, a_f = problem.initial_scale
        X[:, model.tau_index] = problem.terminal_time * u
        X[:, model.scale_index] = a_i + u * (a_f - a_i)
    return X


def fixed_mask(problem: Problem, model: FlowModel, N: int) -> np.ndarray:
    """Which entries of the curve are held: fixed boundary components and tau(0) = 0."""
    fixed = np.zeros((N, model.n), dtype=bool)
    n = problem.system.n
    fixed[0, :n] = ~np.array(problem.start_free)
    fixed[-1, :n] = ~np.array(problem.goal_free)
    if model.free_terminal_time:
        fixed[0, model.tau_index] = True
    return fixed


def check_invertible(model: FlowModel, X: np.ndarray, grid: np.ndarray, which: str) -> None:
    """Raise if F_bar = [F_c | F] is singular (or near it) anywhere on curve ``X``."""
    with np.errstate(all='ignore'):
        Fb = model.fbar(*X.T)
        ok = np.all(np.isfinite(Fb), axis=(1, 2))
        cond = np.full(len(X), np.inf)
        if ok.any():
            cond[ok] = np.linalg.cond(Fb[ok])
    bad = np.flatnonzero(~(cond < SINGULAR_CONDITION))
    if bad.size:
        k = int(bad[0])
        state = ', '.join(f'{nm}={v:.3g}' for nm, v in zip(model.names, X[k]))
        hint = (' (the time scale a must not cross zero: change initial_scale)'
                if model.free_terminal_time and abs(X[k, model.scale_index]) < 1e-6 else
                '; give a complement F_c in the system definition or another initial curve')
        raise SystemDefinitionError(
            f'F_bar = [F_c | F] is singular on the {which} curve at t = {grid[k]:.3g} '
            f'({state}){hint}'
        )


def plan(
    problem: Problem | Mapping[str, Any] | str,
    *,
    on_snapshot: Callable[[Snapshot], None] | None = None,
    should_stop: CancelCheck | None = None,
    timeout: float | None = None,
    **solver: Any,
) -> PlanResult:
    """Plan a motion for ``problem`` by the AGHF (S1-S4); never raises for bad input.

    ``solver`` overrides the problem's solver settings (penalty, grid_points, s_max, form, ...).
    ``on_snapshot`` receives the curve at the scheduled values of s, ``should_stop`` is polled
    at every integrator step (cancellation), ``timeout`` bounds the wall-clock seconds.
    """
    t_start = time.monotonic()
    deadline = None if timeout is None else t_start + timeout
    try:
        if not isinstance(problem, Problem):
            problem = load_problem(problem)
        if solver:
            problem = problem.with_solver(**solver)
        with np.errstate(all='ignore'):
            return _plan(problem, on_snapshot, should_stop, deadline, t_start)
    except SystemDefinitionError as exc:
        return _failure(PlanStatus.INVALID_SYSTEM, str(exc), t_start)
    except ProblemError as exc:
        return _failure(PlanStatus.INVALID_PROBLEM, str(exc), t_start)
    except AghfError as exc:
        return _failure(PlanStatus.INTERNAL_ERROR, str(exc), t_start)
    except Exception as exc:  # last fallback: the caller gets a result, never a trace
        log.exception('plan failed unexpectedly')
        return _failure(PlanStatus.INTERNAL_ERROR, f'internal error: {exc}', t_start)


def _failure(status: PlanStatus, message: str, t_start: float) -> PlanResult:
    return PlanResult(success=False, status=status, message=message,
                      solve_seconds=time.monotonic() - t_start)


def _plan(problem: Problem, on_snapshot, should_stop, deadline, t_start) -> PlanResult:
    settings = problem.solver
    system = problem.system
    columns = complement_columns(system, np.array(problem.start))
    try:
        model = flow_model(system, problem.free_terminal_time, columns)
    except (ValueError, ZeroDivisionError) as exc:
        raise SystemDefinitionError(f'system: F_bar = [F_c | F] is not invertible ({exc})'
                                    ) from None
    N = settings.grid_points
    span = 1.0 if problem.free_terminal_time else problem.terminal_time
    grid = np.linspace(0.0, span, N)
    X0 = initial_curve(problem, model, grid)
    check_invertible(model, X0, grid, 'initial')
    disc = Discretization(model, grid, fixed_mask(problem, model, N), settings.penalty)
    schedule = snapshot_schedule(settings.snapshots, settings.s_max) if on_snapshot else ()
    n = system.n

    def snapshot(s: float, action: float, X: np.ndarray) -> None:
        tt = true_time(disc, X)
        on_snapshot(Snapshot(s, action, tt, X[:, :n].copy(), float(tt[-1])))

    flow = integrate_flow(disc, X0, settings, snapshot_s=schedule,
                          on_snapshot=snapshot if on_snapshot else None,
                          should_stop=should_stop, deadline=deadline)
    status = flow.status
    common = dict(
        state_names=system.states,
        control_names=system.controls,
        action_history=flow.action_history,
        settings=settings.as_dict(),
        curve=flow.curve,
        curve_names=model.names,
        stats={
            's_final': flow.s_final,
            'steps': flow.steps,
            'rhs_evaluations': flow.rhs_evaluations,
            'jacobian_evaluations': flow.jacobian_evaluations,
            'polish_iterations': flow.polish_iterations,
            'polish_restarts': flow.polish_restarts,
            'residual': flow.residual,
            'action': flow.action,
            'model_source': model.source_for_plan(),
        },
    )
    if status < 0 or status in (PlanStatus.CANCELLED, PlanStatus.TIMEOUT):
        return PlanResult(success=False, status=status, message=flow.message,
                          solve_seconds=time.monotonic() - t_start, **common)
    check_invertible(model, flow.curve, grid, 'final')
    ex = extract(disc, flow.curve, settings.substeps)
    held = ~np.array(problem.goal_free)
    miss = np.abs(ex.states[-1] - np.array(problem.goal))[held]
    endpoint_error = float(np.max(miss, initial=0.0))
    message = flow.message
    if not np.isfinite(endpoint_error) or not np.isfinite(ex.energy):
        status = PlanStatus.DIVERGED
        message = (f'{message}; the integrated path is not finite (the dynamics blow up along '
                   'the extracted control): try a shorter terminal_time, another goal or a '
                   'larger penalty')
    elif endpoint_error > settings.endpoint_tolerance:
        status = PlanStatus.ENDPOINT_MISSED
        hint = ('a larger penalty, a longer s_max or another terminal_time guess'
                if problem.free_terminal_time else
                'a longer terminal_time (the goal may be unreachable in this time), '
                'free_terminal_time: true, or a larger penalty')
        message = (f'{message}; the integrated path misses the goal by {endpoint_error:.3g} '
                   f'(tolerance {settings.endpoint_tolerance:g}): try {hint}')
    return PlanResult(
        success=status >= 0,
        status=status,
        message=message,
        terminal_time=ex.terminal_time,
        energy=ex.energy,
        endpoint_error=endpoint_error,
        time=ex.time,
        states=ex.states,
        controls=ex.controls,
        solve_seconds=time.monotonic() - t_start,
        **common,
    )
