"""The front door: ``plan(problem) -> PlanResult``, steps S1-S4 end to end.

Like scipy's ``solve_ivp``, :func:`plan` takes options as keyword arguments and returns a result
with ``success``, ``status`` and ``message``; it never raises for bad input or a failed flow.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .constraints import BOUND_WEIGHT, MAX_WEIGHT, OBSTACLE_WEIGHT, STAGE_FACTOR, KeepClear
from .errors import AghfError, ProblemError, SystemDefinitionError
from .extraction import PathDiverged, extract
from .flow import CancelCheck, Discretization, FlowResult, integrate_flow, newton_polish
from .model import FlowModel, flow_model
from .problem import Limits, Problem, load_problem
from .result import PlanResult, PlanStatus, Snapshot
from .stages import (
    Stage,
    Tightened,
    endpoint_error,
    penalty_of,
    resampled,
    resampled_shift,
    tighten,
)
from .systems import complement_columns

log = logging.getLogger(__name__)

SINGULAR_CONDITION = 1e10
PTC_FIRST_STEP = 1e-3
PTC_GROWTH = 3.0
PTC_MAX_ITER = 60
PTC_TOL = 1e-5
"""The coarse flow: implicit-Euler steps from s = 1e-3, tripled while the action falls as
predicted, for at most 60 steps (the parking flow settles in about 30), until a step moves the
curve by less than 1e-5 of its size: the fine grid's Newton finishes (steps from 1e-2 pick
another basin for some problems of the problem set; 1e-5 ... 1e-3 and growth 2 ... 3 all
reach the flow's plan)."""
PREDICT_ITERATIONS = 2
PREDICT_TOL = 1e-3
"""A tightened problem's coarse analogue is solved roughly (at most 2 Newton iterations, to 1e-3
of the curve's size): its move only predicts the fine curve's (parking's multiplier stage: 6
fine iterations from the last curve, 2 from the predicted one; 3 after 1 coarse iteration)."""
SNAPSHOT_EVERY = 2
CONSTRAINT_STAGES = 8
"""At most this many raises of the obstacle, bound or dynamics weights (constraints.py)."""


def snapshot_schedule(count: int, s_max: float) -> tuple[float, ...]:
    """``count`` values of s, log-spaced over six decades up to ``s_max`` (0 comes first)."""
    if count <= 1:
        return ()
    return tuple(np.logspace(np.log10(s_max) - 6, np.log10(s_max), count - 1))


def state_curve(problem: Problem, grid: np.ndarray) -> np.ndarray:
    """The initial curve's states on the grid: the user's curve, else the straight line."""
    n = problem.system.n
    u = (grid - grid[0]) / (grid[-1] - grid[0])
    start, goal = np.array(problem.start), np.array(problem.goal)
    if problem.initial_curve is None:
        return start + u[:, None] * (goal - start)
    c = problem.initial_curve
    cu = (c.times - c.times[0]) / (c.times[-1] - c.times[0])
    X = np.column_stack([np.interp(u, cu, c.states[:, i]) for i in range(n)])
    X[0] = np.where(problem.start_free, X[0], start)
    X[-1] = np.where(problem.goal_free, X[-1], goal)
    return X


def initial_curve(problem: Problem, model: FlowModel, grid: np.ndarray) -> np.ndarray:
    """The initial curve on the grid: :func:`state_curve` plus, for free T, tau and a."""
    n = problem.system.n
    X = np.zeros((len(grid), model.n))
    X[:, :n] = state_curve(problem, grid)
    if model.free_terminal_time:
        u = (grid - grid[0]) / (grid[-1] - grid[0])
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
        if model.conditioned(*X.T, limit=SINGULAR_CONDITION):
            return  # the cheap bound says so; else the 2-norm condition numbers (an SVD each)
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
    N = settings.grid_points
    span = 1.0 if problem.free_terminal_time else problem.terminal_time
    grid = np.linspace(0.0, span, N)
    columns = complement_columns(system, state_curve(problem, grid))
    try:
        model = flow_model(system, problem.free_terminal_time, columns)
    except SystemDefinitionError:
        raise  # already says what is wrong with the system
    except (ValueError, ZeroDivisionError) as exc:
        raise SystemDefinitionError(f'system: F_bar = [F_c | F] is not invertible ({exc})'
                                    ) from None
    run = _Run(problem, model, grid, on_snapshot, should_stop, deadline,
               KeepClear.of(problem, model))
    guesses = _time_guesses(problem)
    tried = []
    for guess in guesses:
        try:
            attempt = run.attempt(replace(problem, terminal_time=guess))
        except _Stopped as stop:  # no route clear of the obstacles
            return _failure(stop.status, stop.message, t_start)
        tried.append(guess)
        if not attempt.flow.runaway:
            break
    else:
        flow = attempt.flow
        return run.result(
            attempt, PlanStatus.MAX_S_REACHED,
            f'{flow.message}; tried the terminal_time guesses '
            f'{", ".join(f"{g:.3g}" for g in tried)}: give a smaller terminal_time guess, an '
            'initial_curve, or a fixed terminal_time', t_start, **run.path_of(attempt))
    restarted = (f'; restarted from terminal_time {tried[-1]:.3g} after the guess '
                 f'{tried[0]:.3g} ran away to ever longer motions' if len(tried) > 1 else '')
    return run.finish(attempt, restarted, t_start)


def _flow_result(status: PlanStatus, message: str, X: np.ndarray, history: list, steps: int,
                 polish: int, residual: float) -> FlowResult:
    """The FlowResult of the coarse-to-fine path."""
    return FlowResult(status=status, message=message, curve=X, s_final=history[-1][0],
                      action=history[-1][1], action_history=np.array(history), steps=steps,
                      rhs_evaluations=0, jacobian_evaluations=steps + polish,
                      polish_iterations=polish, residual=residual)


def _time_guesses(problem: Problem) -> list[float]:
    """The terminal-time guesses tried in turn: the user's, then halved (free T only)."""
    if not problem.free_terminal_time:
        return [problem.terminal_time]
    restarts = problem.solver.max_restarts
    return [problem.terminal_time / 2**k for k in range(restarts + 1)]


@dataclass
class _Attempt:
    """One flow from one initial curve, and the stages after it."""

    flow: FlowResult
    disc: Discretization
    stages: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)


class _Run:
    """The pieces every attempt of one plan shares: model, grid, callbacks, deadline."""

    def __init__(self, problem, model, grid, on_snapshot, should_stop, deadline, keep_clear):
        self.problem, self.model, self.grid = problem, model, grid
        self.on_snapshot, self.should_stop, self.deadline = on_snapshot, should_stop, deadline
        self.limits_penalty = Limits().max_penalty
        self.keep_clear: KeepClear | None = keep_clear
        self.weights = (OBSTACLE_WEIGHT, BOUND_WEIGHT)
        # The coarse problem and its steady state once the coarse path settled: the first
        # resolve() predicts the tightened problem's fine curve from it.
        self.coarse: tuple[Discretization, np.ndarray] | None = None

    def terms(self) -> tuple:
        """The obstacle and control-bound penalties at the current weights (or none)."""
        return () if self.keep_clear is None else self.keep_clear.terms(*self.weights)

    def check(self) -> None:
        """Raise when cancelled or past the deadline (inside the stages' polish)."""
        if self.should_stop is not None and self.should_stop():
            raise _Stopped(PlanStatus.CANCELLED, 'cancelled while tightening the plan')
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise _Stopped(PlanStatus.TIMEOUT, 'the time limit ran out while tightening the plan')

    def snapshot(self, disc: Discretization, s: float, action: float, X: np.ndarray,
                 stage: int = 0, endpoint_error: float = float('nan')) -> None:
        """Hand the curve to ``on_snapshot`` (the recorder, the node's feedback)."""
        if self.on_snapshot is not None:
            tt = disc.true_time(X)
            n = self.problem.system.n
            self.on_snapshot(Snapshot(s, action, tt, X[:, :n].copy(), float(tt[-1]), stage,
                                      penalty_of(disc), endpoint_error))

    def attempt(self, problem: Problem) -> _Attempt:
        """Flow the initial curve of ``problem`` to its steady state (S3).

        First coarse to fine: implicit-Euler steps of growing length (pseudo-transient
        continuation) on ``coarse_grid_points`` nodes pick the basin for a few ms, and Newton
        finishes on the full grid; when that does not settle, the flow by scipy's integrator on
        the full grid, as the paper's method describes.
        """
        settings, model, grid = problem.solver, self.model, self.grid
        self.coarse = None
        X0 = initial_curve(problem, model, grid)
        if self.keep_clear is not None:  # around the obstacles when the line crosses one
            X0 = self.keep_clear.initial_curve(problem, X0, grid)
            if X0 is None:
                raise _Stopped(PlanStatus.ENDPOINT_MISSED, self.keep_clear.walled_off())
        check_invertible(model, X0, grid, 'initial')
        disc = Discretization(model, grid, fixed_mask(problem, model, len(grid)),
                              settings.penalty, self.terms())
        with np.errstate(all='ignore'):
            finite = bool(np.isfinite(disc.action(X0)))
        if not finite:  # no flow can start from it (scipy's would step on with NaN for ever)
            raise _Stopped(PlanStatus.DIVERGED, (
                'the action is not finite on the initial curve: a value outside the domain of '
                'the dynamics along it (a negative base to a fractional power, say), or numbers '
                'past the range of doubles (a goal or terminal_time near 1e308 or 1e-308); try '
                'an initial_curve that stays in the domain, or another goal or terminal_time'))
        if 3 <= settings.coarse_grid_points < len(grid):
            fast = self.coarse_to_fine(problem, disc, X0)
            if fast is not None:
                return fast
        return self.full_flow(problem, disc, X0)

    def coarse_to_fine(self, problem: Problem, disc: Discretization, X0: np.ndarray
                       ) -> _Attempt | None:
        """Pseudo-transient continuation on a coarse grid, Newton on the full one; or None."""
        settings, model = problem.solver, self.model
        N = settings.coarse_grid_points
        grid = np.linspace(disc.grid[0], disc.grid[-1], N)
        coarse = Discretization(model, grid, fixed_mask(problem, model, N), settings.penalty,
                                disc.terms)
        X = resampled(X0, disc.grid, grid)
        history = [(0.0, coarse.action(X))]
        # Held until the attempt settles: a failed one hands over to the full flow, whose own
        # s starts again at 0, and the recording must show one flow.
        pending = [(0.0, history[0][1], X)] if self.on_snapshot is not None else None

        def on_step(s: float, X: np.ndarray, action: float) -> None:
            history.append((s, action))
            if pending is not None and len(history) % SNAPSHOT_EVERY == 0:
                pending.append((s, history[-1][1], X))

        try:
            X, its, converged = newton_polish(coarse, X, settings, self.check, PTC_FIRST_STEP,
                                              PTC_GROWTH, PTC_MAX_ITER, on_step, PTC_TOL)
            if not converged:
                return None
            X_coarse = X
            X = resampled(X, grid, disc.grid)  # the same ends: the grids share them
            X, its_fine, converged = newton_polish(disc, X, settings, self.check, 1e6)
        except _Stopped as stop:
            self.snapshots_on(disc, pending)
            flow = _flow_result(stop.status, stop.message.replace('while tightening the plan',
                                                                  'during the flow'),
                                X, history, 0, 0, np.nan)
            return _Attempt(flow, disc)
        if not converged:
            return None
        self.coarse = coarse, X_coarse
        self.snapshots_on(disc, pending)
        s, action = history[-1][0], disc.action(X)
        history.append((s, action))
        self.snapshot(disc, s, action, X)
        g = disc.gradient(X).ravel() * disc.free
        flow = _flow_result(
            PlanStatus.CONVERGED,
            f'the flow settled on {N} nodes (implicit-Euler steps of growing length, {its} '
            f'iterations); Newton on {disc.N}: {its_fine} iterations',
            X, history, its, its_fine, float(np.max(np.abs(g))))
        return _Attempt(flow, disc)

    def snapshots_on(self, disc: Discretization, pending: list | None) -> None:
        """Snapshots of coarse curves, interpolated onto the full grid for display."""
        for s, action, X in pending or ():
            grid = np.linspace(disc.grid[0], disc.grid[-1], len(X))
            self.snapshot(disc, s, action, resampled(X, grid, disc.grid))

    def full_flow(self, problem: Problem, disc: Discretization, X0: np.ndarray) -> _Attempt:
        """The heat flow on the full grid by scipy's stiff integrator, then the polish."""
        settings = problem.solver
        schedule = (snapshot_schedule(settings.snapshots, settings.s_max)
                    if self.on_snapshot else ())
        flow = integrate_flow(
            disc, X0, settings, snapshot_s=schedule,
            on_snapshot=(lambda s, a, X: self.snapshot(disc, s, a, X)) if self.on_snapshot
            else None,
            should_stop=self.should_stop, deadline=self.deadline)
        return _Attempt(flow, disc)

    def resolve(self, disc: Discretization, X: np.ndarray) -> tuple[np.ndarray, int, bool]:
        """The steady state of a tightened problem from the last one: Newton (first from the
        curve the coarse grid predicts, when it has one), else the flow."""
        settings = self.problem.solver
        start = self.predicted(disc, X)
        self.coarse = None  # once: the first stage after the flow moves the curve farthest
        its = 0
        if start is not None:
            X_new, its, converged = newton_polish(disc, start, settings, self.check, 1e6)
            if converged:
                return X_new, its, True
        X_new, more, converged = newton_polish(disc, X, settings, self.check, 1e6)
        its += more
        if converged:
            return X_new, its, True
        flow = integrate_flow(disc, X, settings, should_stop=self.should_stop,
                              deadline=self.deadline)
        if flow.status in (PlanStatus.CANCELLED, PlanStatus.TIMEOUT):
            raise _Stopped(flow.status, flow.message.replace('during the flow',
                                                             'while tightening the plan'))
        return flow.curve, its + flow.polish_iterations, flow.status == PlanStatus.CONVERGED

    def predicted(self, disc: Discretization, X: np.ndarray) -> np.ndarray | None:
        """``X`` moved as the coarse curve moves when the coarse problem changes as the fine
        one did (its weights, terms and multipliers, these interpolated); None without a
        coarse curve, or when the move does not lower the fine action.

        Interpolated, the move is smooth and small, unlike the curve itself; Newton then
        starts close to the tightened steady state. Only the first stage after the coarse
        flow is predicted, and not for a quadratic action: on the problem set it is the one
        that moves the curve far (6 -> 2 Newton iterations for parking, 4 -> 2 for the
        free-time gravity problems); later stages, and every stage of a linear system, take 2
        iterations either way, and the prediction would cost more than it saves.
        """
        if self.coarse is None or disc.N != len(self.grid):
            return None  # a grid stage: the coarse problem does not change
        if self.model.affine and not disc.terms:
            return None  # a quadratic action: Newton's first step is exact from anywhere
        last, X_coarse = self.coarse
        coarse = last.copy()
        coarse.d, coarse.terms = disc.d.copy(), disc.terms
        coarse.shift = resampled_shift(disc, last.grid)
        moved, _, _ = newton_polish(coarse, X_coarse, self.problem.solver, self.check, 1e6,
                                    max_iter=PREDICT_ITERATIONS, tol=PREDICT_TOL)
        start = X + resampled(moved - X_coarse, last.grid, disc.grid)
        return start if disc.action(start) < disc.action(X) else None

    def path_of(self, attempt: _Attempt) -> dict[str, Any]:
        """The fields of the path the attempt's last curve drives, for a plan that failed after
        the flow (the answer still carries a path); none when it is not finite."""
        problem = self.problem
        try:
            ex = extract(attempt.disc, attempt.flow.curve, problem.solver.substeps,
                         problem.control_bounds)
        except PathDiverged:
            return {}
        if not np.all(np.isfinite(ex.states)):
            return {}
        return dict(terminal_time=ex.terminal_time, energy=ex.energy, time=ex.time,
                    states=ex.states, controls=ex.controls,
                    endpoint_error=endpoint_error(ex, np.array(problem.goal),
                                                  ~np.array(problem.goal_free)))

    def result(self, attempt: _Attempt, status: PlanStatus, message: str, t_start: float,
               success: bool = False, **fields: Any) -> PlanResult:
        """A PlanResult with the attempt's flow statistics and curve."""
        flow, model, settings = attempt.flow, self.model, self.problem.solver
        system = self.problem.system
        stats = {
            **attempt.extra,
            's_final': flow.s_final,
            'steps': flow.steps,
            'rhs_evaluations': flow.rhs_evaluations,
            'jacobian_evaluations': flow.jacobian_evaluations,
            'polish_iterations': flow.polish_iterations,
            'polish_restarts': flow.polish_restarts,
            'banded_factorisations': flow.banded_factorisations,
            'residual': flow.residual,
            'action': flow.action,
            'stages': [st.as_dict() for st in attempt.stages],
            'model_source': model.source_for_plan(),
        }
        fields.setdefault('curve', flow.curve)
        return PlanResult(
            success=success, status=status, message=message,
            state_names=system.states, control_names=system.controls,
            action_history=flow.action_history, settings=settings.as_dict(),
            curve_names=model.names, stats=stats,
            solve_seconds=time.monotonic() - t_start, **fields)

    def tighten(self, disc: Discretization, X: np.ndarray, on_stage) -> Tightened:
        """The stages of :func:`stages.tighten` for this plan's goal, limits and bounds."""
        problem = self.problem
        return tighten(disc, X, np.array(problem.goal), ~np.array(problem.goal_free),
                       problem.solver, lambda N: fixed_mask(problem, self.model, N),
                       self.check, self.limits_penalty, self.resolve, on_stage,
                       problem.control_bounds)

    def keep_clear_stages(self, attempt: _Attempt, out: Tightened, on_stage) -> Tightened:
        """Raise the obstacle, bound or dynamics weights while :meth:`KeepClear.raises` asks,
        each raise resolved from the last steady state and tightened again."""
        kc, log_ = self.keep_clear, attempt.extra.setdefault('constraint_stages', [])
        for _ in range(CONSTRAINT_STAGES):
            if out.extraction is None:
                break
            raise_penalty, *raise_weights = kc.raises(out.disc, out.curve, out.extraction)
            log_.append({'penalty': penalty_of(out.disc), 'obstacle_weight': self.weights[0],
                         'bound_weight': self.weights[1],
                         **kc.measure(out.disc, out.curve, out.extraction)})
            if not (raise_penalty or any(raise_weights)):
                break
            self.weights = tuple(min(w * STAGE_FACTOR, MAX_WEIGHT) if up else w
                                 for w, up in zip(self.weights, raise_weights))
            disc = out.disc.copy()
            disc.terms = self.terms()
            if raise_penalty:
                disc.d[: self.model.n_penalised] = min(penalty_of(disc) * STAGE_FACTOR,
                                                       MAX_WEIGHT)
            X, _, converged = self.resolve(disc, out.curve)
            if not converged:
                break
            out = self.tighten(disc, X, on_stage)
        return out

    def finish(self, attempt: _Attempt, restarted: str, t_start: float) -> PlanResult:
        """Tighten a settled attempt until the integrated path meets the tolerance (S4)."""
        flow, problem, model = attempt.flow, self.problem, self.model
        settings = problem.solver
        status = flow.status
        if status < 0 or status in (PlanStatus.CANCELLED, PlanStatus.TIMEOUT):
            return self.result(attempt, status, flow.message + restarted, t_start)

        def on_stage(stage: Stage, disc: Discretization, X: np.ndarray) -> None:
            attempt.stages.append(stage)
            if len(attempt.stages) > 1:
                self.snapshot(disc, flow.s_final, disc.action(X), X, len(attempt.stages) - 1,
                              stage.endpoint_error)

        try:
            out = self.tighten(attempt.disc, flow.curve, on_stage)
            if self.keep_clear is not None:
                out = self.keep_clear_stages(attempt, out, on_stage)
        except _Stopped as stop:
            return self.result(attempt, stop.status, stop.message, t_start)
        message = flow.message + restarted + _stages_note(attempt.stages)
        curve = dict(curve=out.curve)
        if out.extraction is None or out.diverged_at is not None:
            # a singular F_bar on the flow's curve is the clearer reason, when it is one
            check_invertible(model, flow.curve, attempt.disc.grid, 'final')
            at = '' if out.diverged_at is None else f' from t = {out.diverged_at:.3g}'
            return self.result(attempt, PlanStatus.DIVERGED, (
                f'{message}; the integrated path is not finite{at} (the dynamics blow up or '
                'leave their domain along the extracted control): try a shorter '
                'terminal_time, another goal or an initial_curve that stays in the domain'),
                t_start, **curve)
        ex, met = out.extraction, out.met
        if self.keep_clear is not None:
            attempt.extra.update(self.keep_clear.measure(out.disc, out.curve, ex))
        if not met:
            status = PlanStatus.ENDPOINT_MISSED
            message = (f'{message}; the integrated path misses the goal by '
                       f'{out.endpoint_error:.3g} (tolerance {settings.tolerance:g}), stopped by '
                       f'{out.why_stopped}: {_miss_hint(problem)}')
        elif (self.keep_clear is not None
              and not self.keep_clear.keeps_clear(attempt.extra.get('clearance'))):
            status, met = PlanStatus.ENDPOINT_MISSED, False
            message = f'{message}; {self.keep_clear.hit_message(attempt.extra)}'
        elif status == PlanStatus.MAX_S_REACHED and len(attempt.stages) > 1:
            status = PlanStatus.CONVERGED  # the stages' polish found the steady state
        check_invertible(model, out.curve, out.disc.grid, 'final')
        return self.result(
            attempt, status, message, t_start, met, terminal_time=ex.terminal_time,
            energy=ex.energy, endpoint_error=out.endpoint_error, time=ex.time, states=ex.states,
            controls=ex.controls, **curve)


class _Stopped(Exception):
    """Cancellation or the time limit, raised inside the stages."""

    def __init__(self, status: PlanStatus, message: str):
        super().__init__(message)
        self.status, self.message = status, message


def _stages_note(stages: list) -> str:
    """What the stages after the flow did, for the message."""
    if len(stages) <= 1:
        return ''
    last = stages[-1]
    return (f'; {len(stages) - 1} tightening stage(s) to penalty {last.penalty:g}, '
            f'{last.grid_points} grid points')


def _miss_hint(problem: Problem) -> str:
    if problem.free_terminal_time:
        return ('try another terminal_time guess, an initial_curve, or a fixed terminal_time (a '
                'free-time minimum-energy problem may have no minimum from this start: its '
                'energy can fall for ever as T grows)')
    return ('the goal may be unreachable in this time: try a longer terminal_time or '
            'free_terminal_time: true')
