"""Adaptive accuracy: after the flow, tighten the problem until the integrated path meets the
tolerance.

The flow's steady state obeys the dynamics only up to the penalty (the curve slips by about
``1/sqrt(penalty)`` in the uncontrolled directions) and to the grid (the midpoint rule against the
true dynamics). Each stage measures the integrated path's endpoint error and removes the larger
cause, warm-started from the last steady state so that the Newton polish needs a few iterations:
an augmented-Lagrangian multiplier update (``Discretization.shift``, Kim & Park's EL-AGHF idea;
the penalty is raised tenfold only when the updates stall) or, with ``enforce: penalty``, the
penalty alone raised tenfold; or a finer grid, the curve interpolated onto it, when what remains is
discretisation error.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .extraction import (
    Extraction,
    PathDiverged,
    drive,
    extract,
    midpoint_controls,
    slip_path_end,
)
from .flow import Discretization
from .model import FlowModel
from .settings import SolverSettings

STALL = 0.25
"""Multiplier updates that shrink the defect by less than this factor raise the penalty."""
GRID_MARGIN = 0.3
"""A refined grid aims at this fraction of the tolerance (the error falls as 1/N^2)."""
MAX_GRID_FACTOR = 4.0


@dataclass(frozen=True)
class Stage:
    """One stage of a plan: what it did, on which grid and penalty, and the error it left."""

    kind: str
    penalty: float
    grid_points: int
    endpoint_error: float
    defect: float
    newton_iterations: int
    seconds: float

    def as_dict(self) -> dict:
        """A JSON-able mapping (stats, the recording, the action feedback)."""
        return {k: (float(v) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class Tightened:
    """The outcome of :func:`tighten`: the last discretisation, curve and extraction."""

    disc: Discretization
    curve: np.ndarray
    extraction: Extraction | None
    endpoint_error: float
    stages: tuple[Stage, ...]
    met: bool
    diverged_at: float | None = None
    why_stopped: str = ''


Step = Tightened | str | tuple[str, Discretization, np.ndarray]
"""What comes after a stage: the outcome, 'substeps' (extract again), or the next stage's kind
and problem."""


def endpoint_error(ex: Extraction, goal: np.ndarray, held: np.ndarray) -> float:
    """The largest miss of the integrated path's end on the fixed goal components."""
    return float(np.max(np.abs(ex.states[-1] - goal)[held], initial=0.0))


def largest_defect(disc: Discretization, X: np.ndarray) -> float:
    """The largest dynamics defect (the penalised components of w) on the curve."""
    return float(np.max(np.abs(disc.defect(X)), initial=0.0))


def resampled(X: np.ndarray, grid: np.ndarray, new_grid: np.ndarray) -> np.ndarray:
    """Curve ``X`` on ``grid`` linearly interpolated onto ``new_grid``."""
    return np.column_stack([np.interp(new_grid, grid, X[:, i]) for i in range(X.shape[1])])


def refine_grid(disc: Discretization, X: np.ndarray, N: int,
                fixed_mask: Callable[[int], np.ndarray]) -> tuple[Discretization, np.ndarray]:
    """The curve and the multipliers interpolated onto ``N`` equally spaced nodes."""
    grid = np.linspace(disc.grid[0], disc.grid[-1], N)
    X_new = resampled(X, disc.grid, grid)
    X_new[0], X_new[-1] = X[0], X[-1]
    new = Discretization(disc.model, grid, fixed_mask(N), penalty_of(disc), disc.terms)
    new.d = disc.d.copy()
    new.shift = resampled_shift(disc, grid)
    return new, X_new


def resampled_shift(disc: Discretization, grid: np.ndarray) -> np.ndarray:
    """The multipliers of ``disc`` (per interval) interpolated onto the intervals of ``grid``."""
    return resampled(disc.shift, (disc.grid[:-1] + disc.grid[1:]) / 2, (grid[:-1] + grid[1:]) / 2)


@dataclass
class _Tightening:
    """The state of :func:`tighten`: its arguments and the stages so far."""

    goal: np.ndarray
    held: np.ndarray
    settings: SolverSettings
    fixed_mask: Callable[[int], np.ndarray]
    max_penalty: float
    resolve: Callable[[Discretization, np.ndarray], tuple[np.ndarray, int, bool]]
    on_stage: Callable[[Stage, Discretization, np.ndarray], None] | None
    bounds: np.ndarray | None
    stages: list[Stage] = field(default_factory=list)
    last_defect: float = np.inf
    substeps: int = 1

    def after_met(self, disc: Discretization, X: np.ndarray, ex: Extraction, err: float,
                  met: Tightened | None = None) -> Step:
        """A path that meets the tolerance: the outcome (``met``, or one made here) if its RK4
        is converged, i.e. its end moves by less than a quarter of the tolerance with twice
        the substeps. Else 'substeps' (they double: the next extraction uses them), or, at
        :data:`MAX_SUBSTEPS`, a finer grid (its shorter intervals are what RK4 still needs);
        past the grid-point limit, a failure: a path not resolved is not the true dynamics'."""
        finer = drive(disc.model, ex.states[0], ex.time, ex.controls, 2 * self.substeps)
        moved = float(np.max(np.abs(finer[-1] - ex.states[-1]), initial=0.0))
        if moved <= 0.25 * self.settings.tolerance:
            return met if met is not None else self.done(disc, X, ex, err, True)
        if self.substeps < MAX_SUBSTEPS:
            self.substeps *= 2
            return 'substeps'
        N = _finer(disc.N, moved, self.settings)  # the grid stage's rule, for the path's miss
        if N is None:
            return self.done(disc, X, ex, max(err, moved), False, why_stopped=(
                f'the grid-point limit ({self.settings.max_grid_points}), on which the '
                f'integrated path is not resolved: with twice its {MAX_SUBSTEPS} RK4 substeps '
                f'its end moves by {moved:.3g}'))
        return ('grid', *refine_grid(disc, X, N, self.fixed_mask))

    def record(self, kind: str, disc: Discretization, X: np.ndarray, err: float,
               defect: float, its: int, t0: float) -> None:
        self.stages.append(Stage(kind, penalty_of(disc), disc.N, err, defect, its,
                                 time.monotonic() - t0))
        if self.on_stage is not None:
            self.on_stage(self.stages[-1], disc, X)

    def done(self, disc, X, ex, err, met: bool, **why) -> Tightened:
        return Tightened(disc, X, ex, err, tuple(self.stages), met, **why)

    def next_stage(self, disc: Discretization, X: np.ndarray, ex: Extraction, err: float,
                   defect: float) -> tuple[str, Discretization, np.ndarray] | Tightened:
        """The next stage's kind and problem, or the outcome when no stage is left to try."""
        settings, t0 = self.settings, time.monotonic()
        if _enforce_next(disc, X, ex, self.goal, self.held, defect, self.substeps):
            new = disc.copy()
            kind = _enforce(new, X, settings, defect, self.last_defect, self.max_penalty)
            if kind is None:
                return self.done(disc, X, ex, err, False,
                                 why_stopped=f'the penalty limit ({self.max_penalty:g})')
            self.last_defect = defect
            return kind, new, X
        corrected = correct_controls(disc.model, ex, self.goal, self.held,
                                     settings.tolerance, self.substeps, self.bounds)
        if corrected is not None:
            err = endpoint_error(corrected, self.goal, self.held)
            self.record('shooting', disc, X, err, defect, 0, t0)
            return self.done(disc, X, corrected, err, True)
        N = _finer(disc.N, err, settings)
        if N is None:
            return self.done(disc, X, ex, err, False, why_stopped=(
                f'the grid-point limit ({settings.max_grid_points})'))
        return ('grid', *refine_grid(disc, X, N, self.fixed_mask))


def tighten(
    disc: Discretization,
    X: np.ndarray,
    goal: np.ndarray,
    held: np.ndarray,
    settings: SolverSettings,
    fixed_mask: Callable[[int], np.ndarray],
    check: Callable[[], None],
    max_penalty: float,
    resolve: Callable[[Discretization, np.ndarray], tuple[np.ndarray, int, bool]],
    on_stage: Callable[[Stage, Discretization, np.ndarray], None] | None = None,
    bounds: np.ndarray | None = None,
) -> Tightened:
    """Stages until the integrated path meets ``settings.tolerance`` on the held goal entries.

    Bounded by ``settings.max_stages``, ``settings.max_grid_points``, ``max_penalty`` and the
    caller's ``check`` (cancellation, time limit). ``resolve(disc, X)`` finds the steady state of
    the tightened problem from the last one: ``(curve, iterations, converged)``. ``on_stage`` sees
    every stage's result. ``bounds`` (m x 2) clip the extracted controls.
    """
    run = _Tightening(goal, held, settings, fixed_mask, max_penalty, resolve, on_stage, bounds,
                      substeps=settings.substeps)
    kind, its, t0 = 'flow', 0, time.monotonic()
    while True:
        try:
            ex = extract(disc, X, run.substeps, bounds)
        except PathDiverged as exc:
            return run.done(disc, X, None, np.inf, False, diverged_at=exc.time)
        err, defect = endpoint_error(ex, goal, held), largest_defect(disc, X)
        run.record(kind, disc, X, err, defect, its, t0)
        if not np.isfinite(err) or not np.isfinite(ex.energy):
            return run.done(disc, X, ex, err, False, diverged_at=float(ex.time[-1]))
        if err > settings.tolerance and _clipped(disc, X, bounds):
            # The miss is the clipping's, which no stage here removes: the caller raises the
            # bound's weight first (constraints.KeepClear), then tightens again.
            return run.done(disc, X, ex, err, False,
                            why_stopped='the control bounds, which clip the controls')
        t0 = time.monotonic()
        if err <= settings.tolerance:
            step = run.after_met(disc, X, ex, err)
        elif len(run.stages) > settings.max_stages:
            return run.done(disc, X, ex, err, False,
                            why_stopped=f'the stage limit ({settings.max_stages})')
        else:
            check()
            step = run.next_stage(disc, X, ex, err, defect)
            if isinstance(step, Tightened) and step.met:
                step = run.after_met(step.disc, step.curve, step.extraction, step.endpoint_error,
                                     step)
        if step == 'substeps':
            kind, its = 'substeps', 0
            continue
        if isinstance(step, Tightened):
            return step
        check()
        kind, new_disc, new_X = step
        new_X, its, converged = resolve(new_disc, new_X)
        if not converged:
            return run.done(disc, X, ex, err, False,
                            why_stopped=f'a {kind} stage that did not settle')
        disc, X = new_disc, new_X


def _enforce_next(disc: Discretization, X: np.ndarray, ex: Extraction, goal: np.ndarray,
                  held: np.ndarray, defect: float, substeps: int) -> bool:
    """Whether the next stage enforces the dynamics (else it refines the grid).

    The path driven by the controls plus the curve's slip misses the goal only by the
    discretisation; its distance to the integrated path is the slip's share of the miss.
    """
    if defect <= 0:
        return False
    with np.errstate(all='ignore'):
        try:
            end = slip_path_end(disc, X, substeps)
        except PathDiverged:
            return True
    by_slip = float(np.max(np.abs(ex.states[-1] - end)[held], initial=0.0))
    by_grid = float(np.max(np.abs(end - goal)[held], initial=0.0))
    return not by_slip < by_grid


MAX_SUBSTEPS = 16
"""The integrated path's RK4 takes up to this many substeps per interval, doubled while its end
moves by more than a quarter of the tolerance (the path must be the true dynamics' to that);
past it, the grid is refined instead."""
SHOOTING_ITERATIONS = 4
SHOOTING_HALVINGS = 6
SHOOTING_STEP = 1e-6


def correct_controls(model: FlowModel, ex: Extraction, goal: np.ndarray, held: np.ndarray,
                     tolerance: float, substeps: int, bounds: np.ndarray | None = None
                     ) -> Extraction | None:
    """The returned controls nudged so that the integrated path meets the goal: Newton on the
    endpoint (single shooting), each step the least nudge in a smooth basis (``2n + 2``
    Legendre polynomials per control, more than the ``n`` conditions, so the minimum-norm
    step stays small where the endpoint is insensitive), halved until the miss shrinks. For a
    miss that is discretisation error (small, smooth); None when it does not meet
    ``tolerance`` in a few iterations. With ``bounds`` the nudged controls are clipped to them.
    """
    time, controls = ex.time, ex.controls
    T = time[-1] - time[0]
    basis = np.polynomial.legendre.legvander(2 * (time - time[0]) / T - 1, 2 * len(goal) + 1)
    m, k = controls.shape[1], basis.shape[1]
    states = ex.states

    def run(trial: np.ndarray) -> np.ndarray:
        if bounds is not None:
            trial = np.clip(trial, bounds[:, 0], bounds[:, 1])
        return drive(model, ex.states[0], time, trial, substeps)

    def miss_of(states: np.ndarray) -> float:
        return float(np.max(np.abs(states[-1] - goal)[held], initial=0.0))

    miss = miss_of(states)
    for _ in range(SHOOTING_ITERATIONS):
        if miss <= 0.5 * tolerance:
            break
        S = _sensitivity(run, controls, states[-1], basis, held)
        alpha = np.linalg.lstsq(S, -(states[-1] - goal)[held], rcond=None)[0].reshape(m, k)
        step = basis @ alpha.T
        for _ in range(SHOOTING_HALVINGS):
            try:
                trial_states = run(controls + step)
            except PathDiverged:
                trial_states = None
            if trial_states is not None and miss_of(trial_states) < miss:
                controls, states = controls + step, trial_states
                miss = miss_of(states)
                break
            step = step / 2
        else:
            return None
    if miss > tolerance:
        return None
    if states is ex.states:
        return ex
    if bounds is not None:
        controls = np.clip(controls, bounds[:, 0], bounds[:, 1])
    dt = np.diff(time)[:, None]
    u0, u1 = controls[:-1], controls[1:]
    energy = float(np.sum(dt * (u0**2 + u0 * u1 + u1**2)) / 3)  # exact for linear segments
    return Extraction(time, controls, states, ex.terminal_time, energy)


def _sensitivity(run: Callable[[np.ndarray], np.ndarray], controls: np.ndarray,
                 end: np.ndarray, basis: np.ndarray, held: np.ndarray) -> np.ndarray:
    """d end[held] / d alpha for controls + basis @ alpha.T, by forward differences."""
    m, k = controls.shape[1], basis.shape[1]
    scale = SHOOTING_STEP * max(1.0, float(np.max(np.abs(controls))))
    S = np.empty((int(held.sum()), m * k))
    for j in range(m):
        for i in range(k):
            trial = controls.copy()
            trial[:, j] += scale * basis[:, i]
            S[:, j * k + i] = (run(trial)[-1] - end)[held] / scale
    return S


def _clipped(disc: Discretization, X: np.ndarray, bounds: np.ndarray | None) -> bool:
    """Whether the curve's controls leave the bounds (so extraction clips them)."""
    if bounds is None:
        return False
    u = midpoint_controls(disc, X)
    return bool(np.any(u < bounds[:, 0]) or np.any(u > bounds[:, 1]))


def penalty_of(disc: Discretization) -> float:
    """The dynamics penalty of a discretisation (1 when nothing is penalised)."""
    return float(disc.d[0]) if disc.model.n_penalised else 1.0


def _enforce(disc: Discretization, X: np.ndarray, settings: SolverSettings, defect: float,
             last_defect: float, max_penalty: float) -> str | None:
    """Make the next steady state obey the dynamics better; the stage's kind, or None."""
    k = disc.model.n_penalised
    raise_penalty = settings.enforce == 'penalty' or defect > STALL * last_defect
    if raise_penalty:
        if disc.d[0] * 10 > max_penalty:
            return None
        disc.d[:k] *= 10
    if settings.enforce == 'multipliers':
        disc.shift[:, :k] -= disc.defect(X)
        return 'penalty+multipliers' if raise_penalty else 'multipliers'
    return 'penalty'


def _finer(N: int, err: float, settings: SolverSettings) -> int | None:
    """Grid points for the next stage (the error falls as 1/N^2), or None past the limit."""
    if N >= settings.max_grid_points:
        return None
    factor = min(max(np.sqrt(err / (GRID_MARGIN * settings.tolerance)), 1.5), MAX_GRID_FACTOR)
    return int(min(np.ceil((N - 1) * factor) + 1, settings.max_grid_points))
