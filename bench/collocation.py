"""Direct-collocation references (CasADi + IPOPT) for aghf_planner problems and parking.

Any :class:`aghf_planner.Problem` (fixed or free terminal time, free start/goal components) is
solved for minimum E = int |u|^2 dt, optionally with control bounds [lo, hi] per control and disc
obstacles in the pose coordinates (x, y of ``system.pose_map()``), kept at the collocation points
as (x - cx)^2 + (y - cy)^2 >= (r + margin)^2. The system's sympy expressions are turned into
CasADi by ``sympy.lambdify`` on SX symbols (the expressions were parsed by the project's whitelist
parser; no text is evaluated here).

Formulation: time scaled to [0, 1] with T a decision variable (fixed by equal bounds when the
problem's T is fixed), Legendre collocation of degree 3 on equal intervals (the layout of CasADi's
direct_collocation example), states at the collocation points as variables, controls piecewise
constant (one per interval) or piecewise linear (one per interval boundary, continuous), built as
an SX nlpsol. The boundary values, the masks, T and the guess enter only as bounds and the
starting point, so :class:`CollocationNLP` builds once and re-solves (the issue 10 baseline).

The unicycle parallel-parking case (``solve_parallel_parking``): unit speed, (0, 0, 0) to
(0, 1, 0), free T. The problem has no global minimum (E -> 0 as T -> infinity with ever larger
S-curves), so the initial guess selects the local optimum. The guess used there is the
two-semicircle path (T = pi/2, u = +4 then -4, E = 8 pi), which lands on the local optimum the
AGHF paper reports as T ~ 1.4072, E ~ 21.10. (A PMP shooting solve started from this solution
gives the exact extremal T = 1.406996, E = 21.160663, u(0) = 4; with 100 piecewise-constant
intervals the NLP gives T = 1.406861, E = 21.162920, which converges to it at O(h^2) as the
intervals are refined.)
"""

from __future__ import annotations

import statistics
import sys
import time as _time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import sympy
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import aghf_planner as ap  # noqa: E402
from aghf_planner.problem import read_problem_file  # noqa: E402

START = np.array([0.0, 0.0, 0.0])
GOAL = np.array([0.0, 1.0, 0.0])
T_BOUNDS = (0.1, 10.0)
SEMICIRCLE_TIME = np.pi / 2  # two semicircles of radius 1/4 shift the unicycle sideways by 1
IPOPT_OPTIONS = {
    'ipopt.print_level': 0,
    'print_time': False,
    'ipopt.sb': 'yes',
    'ipopt.tol': 1e-8,
    'ipopt.max_iter': 1000,
    'ipopt.max_cpu_time': 60.0,
}
CONTROL_MODES = ('constant', 'linear')
CONSTRAINT_KEYS = ('obstacles', 'control_bounds')
# sympy function names (as lambdify prints them) -> CasADi; pi and E come from 'math'.
CASADI_FUNCTIONS: dict[str, Any] = {
    'sin': ca.sin, 'cos': ca.cos, 'tan': ca.tan, 'asin': ca.asin, 'acos': ca.acos,
    'atan': ca.atan, 'atan2': ca.atan2, 'sinh': ca.sinh, 'cosh': ca.cosh, 'tanh': ca.tanh,
    'asinh': ca.asinh, 'acosh': ca.acosh, 'atanh': ca.atanh, 'exp': ca.exp, 'log': ca.log,
    'sqrt': ca.sqrt, 'Abs': ca.fabs, 'abs': ca.fabs, 'sign': ca.sign, 'Min': ca.fmin,
    'Max': ca.fmax, 'min': ca.fmin, 'max': ca.fmax,
}
REINTEGRATION_TOL = {'rtol': 1e-11, 'atol': 1e-12}


@dataclass(frozen=True)
class Obstacle:
    """A disc in the pose plane (x, y) to keep clear of by its radius plus a margin."""

    center: tuple[float, float]
    radius: float
    margin: float = 0.0


@dataclass(frozen=True)
class Constraints:
    """Path constraints the planner does not read yet: disc obstacles and control bounds."""

    obstacles: tuple[Obstacle, ...] = ()
    control_bounds: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class Guess:
    """An initial guess: states (K x n) and optionally controls (K x m) at times on [0, T_g]."""

    times: np.ndarray
    states: np.ndarray
    controls: np.ndarray | None = None


@dataclass(frozen=True)
class CollocationResult:
    """Solution of one collocation solve; states and time are on the N+1 interval boundaries."""

    success: bool
    status: str
    terminal_time: float
    energy: float
    endpoint_error: float  # re-integrated (solve_ivp), over the fixed goal components
    final_state: np.ndarray  # the re-integrated state at T
    build_seconds: float
    solve_seconds: float
    iterations: int
    intervals: int
    control_mode: str
    time: np.ndarray  # (N+1,)
    states: np.ndarray  # (N+1, n)
    controls: np.ndarray  # (N, m) constant per interval, or (N+1, m) at the boundaries
    min_clearance: float | None  # least distance beyond radius + margin along the re-integration
    time_at_bound: bool  # free T ended on one of its bounds (no interior optimum found)


def constraints_from_mapping(data: Mapping[str, Any]) -> tuple[dict[str, Any], Constraints]:
    """Split the proposed ``obstacles:`` / ``control_bounds:`` keys off a problem mapping."""
    rest = {k: v for k, v in data.items() if k not in CONSTRAINT_KEYS}
    obstacles = tuple(
        Obstacle(tuple(float(c) for c in o['center']), float(o['radius']),
                 float(o.get('margin', 0.0)))
        for o in data.get('obstacles') or ()
    )
    bounds = data.get('control_bounds')
    if bounds is not None:
        bounds = tuple((float(lo), float(hi)) for lo, hi in bounds)
    return rest, Constraints(obstacles, bounds)


def load_reference_problem(path: str | Path) -> tuple[ap.Problem, Constraints]:
    """A problem file with the proposed constraint keys: the Problem and its Constraints."""
    rest, constraints = constraints_from_mapping(read_problem_file(path))
    return ap.load_problem(rest), constraints


def _vector_field_expressions(system) -> tuple[list[sympy.Symbol], list[sympy.Symbol], list]:
    xs = list(system.symbols)
    us = [sympy.Symbol(f'_u{j}', real=True) for j in range(system.m)]
    exprs = [h + sum(f * u for f, u in zip(row, us)) for h, row in zip(system.drift,
                                                                         system.inputs)]
    return xs, us, exprs


def casadi_vector_field(system) -> ca.Function:
    """xdot = h(x) + F(x) u as a CasADi SX Function f(x, u), from the sympy expressions."""
    xs, us, exprs = _vector_field_expressions(system)
    fn = sympy.lambdify([*xs, *us], exprs, modules=[CASADI_FUNCTIONS, 'math'])
    x = ca.SX.sym('x', system.n)
    u = ca.SX.sym('u', system.m)
    out = fn(*[x[i] for i in range(system.n)], *[u[j] for j in range(system.m)])
    return ca.Function('f', [x, u], [ca.vertcat(*[ca.SX(e) for e in out])])


def numpy_vector_field(system):
    """The same vector field for numpy (re-integration): f(x, u) -> xdot array."""
    xs, us, exprs = _vector_field_expressions(system)
    fn = sympy.lambdify([*xs, *us], exprs, modules='numpy')
    return lambda x, u: np.array(fn(*x, *u), dtype=float)


def collocation_coefficients(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return tau (with 0 prepended) and the C, D, B matrices from the Lagrange basis on tau.

    C[j, r] is the derivative of basis j at tau_r, D[j] its value at 1 (continuity) and B[j] its
    integral over [0, 1] (quadrature), exactly as in CasADi's direct_collocation example.
    """
    tau = np.append(0.0, ca.collocation_points(degree, 'legendre'))
    n = degree + 1
    c = np.zeros((n, n))
    d = np.zeros(n)
    b = np.zeros(n)
    for j in range(n):
        p = np.poly1d([1.0])
        for r in range(n):
            if r != j:
                p *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        d[j] = p(1.0)
        dp = np.polyder(p)
        c[j, :] = [dp(tau[r]) for r in range(n)]
        b[j] = np.polyint(p)(1.0)
    return tau, c, d, b


def straight_line_guess(problem: ap.Problem, terminal_time: float | None = None) -> Guess:
    """The straight line from start to goal over [0, T_g] with zero control (the AGHF's start)."""
    t_g = problem.terminal_time if terminal_time is None else float(terminal_time)
    states = np.array([problem.start, problem.goal], dtype=float)
    return Guess(np.array([0.0, t_g]), states, np.zeros((2, problem.system.m)))


def _interp(times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(at, times, values[:, i]) for i in range(values.shape[1])], axis=-1)


class CollocationNLP:
    """The collocation NLP of one system and constraint set, built once and solved many times.

    Start, goal, masks and T enter as variable bounds, the guess as the starting point: a
    re-solve reuses the compiled nlpsol (no symbolic work).
    """

    def __init__(self, problem: ap.Problem, constraints: Constraints = Constraints(),
                 intervals: int = 100, degree: int = 3, controls: str = 'linear') -> None:
        if controls not in CONTROL_MODES:
            raise ValueError(f'controls: {controls!r} is not one of {CONTROL_MODES}')
        system = problem.system
        if constraints.control_bounds is not None and len(constraints.control_bounds) != system.m:
            raise ValueError(f'control_bounds: expected {system.m} [lo, hi] pairs')
        self.problem, self.constraints = problem, constraints
        self.intervals, self.degree, self.control_mode = intervals, degree, controls
        self.n, self.m = system.n, system.m
        self.tau, c, d, b = collocation_coefficients(degree)
        build_start = _time.perf_counter()
        f = casadi_vector_field(system)
        pose = system.pose_map()
        xy = None
        if constraints.obstacles:
            if 'x' not in pose or 'y' not in pose:
                raise ValueError('obstacles: the system has no x, y pose map')
            xy = (system.states.index(pose['x']), system.states.index(pose['y']))
        n, m, N = self.n, self.m, intervals
        t_final = ca.SX.sym('T')
        h = t_final / N
        w: list[ca.SX] = [t_final]
        kinds: list[tuple[str, int]] = [('T', 1)]  # layout of w, for bounds and the guess
        g: list[ca.SX] = []
        glb: list[float] = []
        x_k = ca.SX.sym('X_0', n)
        u_next = ca.SX.sym('U_0', m) if controls == 'linear' else None
        w.append(x_k)
        kinds.append(('X0', n))
        if u_next is not None:
            w.append(u_next)
            kinds.append(('U', m))
        energy = 0

        def clear(state: ca.SX) -> None:
            for ob in constraints.obstacles:
                g.append((state[xy[0]] - ob.center[0]) ** 2 + (state[xy[1]] - ob.center[1]) ** 2)
                glb.append((ob.radius + ob.margin) ** 2)

        clear(x_k)
        for k in range(N):
            if controls == 'linear':
                u_k, u_next = u_next, ca.SX.sym(f'U_{k + 1}', m)
                u_at = [(1 - self.tau[j]) * u_k + self.tau[j] * u_next
                        for j in range(1, degree + 1)]
                energy = energy + h / 3 * (ca.sumsqr(u_k) + ca.dot(u_k, u_next)
                                           + ca.sumsqr(u_next))
            else:
                u_k = ca.SX.sym(f'U_{k}', m)
                w.append(u_k)
                kinds.append(('U', m))
                u_at = [u_k] * degree
                energy = energy + h * ca.sumsqr(u_k)
            xc = [ca.SX.sym(f'X_{k}_{j}', n) for j in range(1, degree + 1)]
            w += xc
            kinds += [(f'C{j}', n) for j in range(1, degree + 1)]
            x_end = d[0] * x_k
            for j in range(1, degree + 1):
                xp = c[0, j] * x_k
                for r in range(degree):
                    xp = xp + c[r + 1, j] * xc[r]
                g.append(h * f(xc[j - 1], u_at[j - 1]) - xp)
                glb += [0.0] * n
                x_end = x_end + d[j] * xc[j - 1]
                clear(xc[j - 1])
            x_k = ca.SX.sym(f'X_{k + 1}', n)
            w.append(x_k)
            kinds.append(('XN' if k == N - 1 else 'X', n))
            if controls == 'linear':
                w.append(u_next)
                kinds.append(('U', m))
            g.append(x_end - x_k)
            glb += [0.0] * n
            clear(x_k)
        self.kinds = kinds
        nlp = {'x': ca.vertcat(*w), 'f': energy, 'g': ca.vertcat(*g)}
        self.solver = ca.nlpsol('collocation', 'ipopt', nlp, IPOPT_OPTIONS)
        self.lbg = np.array(glb)
        self.ubg = np.where(self.lbg > 0, np.inf, 0.0)
        self.build_seconds = _time.perf_counter() - build_start
        self._f_numpy = numpy_vector_field(system)

    def _layout(self, start, goal, terminal_time, t_bounds, guess: Guess):
        """Bounds and starting point of w for these boundary values, T and guess."""
        p, N = self.problem, self.intervals
        start_lo = [-np.inf if free else v for v, free in zip(start, p.start_free)]
        start_hi = [np.inf if free else v for v, free in zip(start, p.start_free)]
        goal_lo = [-np.inf if free else v for v, free in zip(goal, p.goal_free)]
        goal_hi = [np.inf if free else v for v, free in zip(goal, p.goal_free)]
        bounds = self.constraints.control_bounds
        u_lo = [-np.inf] * self.m if bounds is None else [lo for lo, _ in bounds]
        u_hi = [np.inf] * self.m if bounds is None else [hi for _, hi in bounds]
        if p.free_terminal_time:
            t_lo, t_hi = t_bounds or (terminal_time / 50, terminal_time * 50)
        else:
            t_lo = t_hi = terminal_time
        t_g = guess.times[-1]
        gx = lambda s: _interp(guess.times, guess.states, s * t_g)  # noqa: E731
        gu_values = (np.zeros((len(guess.times), self.m)) if guess.controls is None
                     else guess.controls)
        gu = lambda s: _interp(guess.times, gu_values, s * t_g)  # noqa: E731
        lbw, ubw, w0 = [t_lo], [t_hi], [terminal_time]
        k_state, k_ctrl = 0, 0  # boundary index of the next X and U
        for kind, size in self.kinds[1:]:
            if kind == 'U':
                s = (k_ctrl + (0.5 if self.control_mode == 'constant' else 0.0)) / N
                lbw += u_lo
                ubw += u_hi
                w0 += gu(np.array([s]))[0].tolist()
                k_ctrl += 1
                continue
            if kind.startswith('C'):
                s = (k_state - 1 + self.tau[int(kind[1:])]) / N
                lo, hi = [-np.inf] * size, [np.inf] * size
            else:
                s = k_state / N
                lo, hi = {'X0': (start_lo, start_hi), 'XN': (goal_lo, goal_hi)}.get(
                    kind, ([-np.inf] * size, [np.inf] * size))
                k_state += 1
            lbw += lo
            ubw += hi
            w0 += gx(np.array([s]))[0].tolist()
        return np.array(lbw), np.array(ubw), np.array(w0)

    def solve(self, start=None, goal=None, terminal_time: float | None = None,
              guess: Guess | None = None,
              t_bounds: tuple[float, float] | None = None) -> CollocationResult:
        """Solve from ``guess`` (default: the straight line over T_g); T is the guess if free."""
        p = self.problem
        start = np.asarray(p.start if start is None else start, dtype=float)
        goal = np.asarray(p.goal if goal is None else goal, dtype=float)
        t_g = float(p.terminal_time if terminal_time is None else terminal_time)
        if guess is None:
            guess = Guess(np.array([0.0, t_g]), np.array([start, goal]))
        lbw, ubw, w0 = self._layout(start, goal, t_g, t_bounds, guess)
        solve_start = _time.perf_counter()
        sol = self.solver(x0=w0, lbx=lbw, ubx=ubw, lbg=self.lbg, ubg=self.ubg)
        solve_seconds = _time.perf_counter() - solve_start
        stats = self.solver.stats()
        w_opt = np.asarray(sol['x']).ravel()
        states, controls, offset = [], [], 0
        for kind, size in self.kinds:
            chunk = w_opt[offset:offset + size]
            offset += size
            if kind == 'U':
                controls.append(chunk)
            elif kind in ('X0', 'X', 'XN'):
                states.append(chunk)
        t_opt = float(w_opt[0])
        states, controls = np.array(states), np.array(controls)
        final, clearance = self.reintegrate(t_opt, states[0], controls)
        fixed = ~np.array(p.goal_free)
        error = float(np.max(np.abs(final - goal)[fixed])) if fixed.any() else 0.0
        at_bound = p.free_terminal_time and bool(
            min(abs(t_opt - lbw[0]), abs(t_opt - ubw[0])) < 1e-6 * max(1.0, t_opt))
        return CollocationResult(
            success=bool(stats['success']), status=str(stats['return_status']),
            terminal_time=t_opt, energy=float(sol['f']), endpoint_error=error,
            final_state=final, build_seconds=self.build_seconds, solve_seconds=solve_seconds,
            iterations=int(stats['iter_count']), intervals=self.intervals,
            control_mode=self.control_mode, time=np.linspace(0.0, t_opt, self.intervals + 1),
            states=states, controls=controls, min_clearance=clearance, time_at_bound=at_bound,
        )

    def reintegrate(self, terminal_time: float, x0: np.ndarray, controls: np.ndarray
                    ) -> tuple[np.ndarray, float | None]:
        """Final state (solve_ivp, per interval) of the controls, and the least clearance."""
        h = terminal_time / self.intervals
        state = np.array(x0, dtype=float)
        obstacles = self.constraints.obstacles
        pose = self.problem.system.pose_map()
        states = self.problem.system.states
        clearance = np.inf
        for k in range(self.intervals):
            if self.control_mode == 'linear':
                u0, u1 = controls[k], controls[k + 1]
            else:
                u0 = u1 = controls[k]
            sol = solve_ivp(
                lambda t, z, u0=u0, u1=u1: self._f_numpy(z, u0 + (u1 - u0) * (t / h)),
                (0.0, h), state, method='DOP853', dense_output=bool(obstacles),
                **REINTEGRATION_TOL,
            )
            state = sol.y[:, -1]
            if obstacles:
                path = sol.sol(np.linspace(0.0, h, 9))
                px = path[states.index(pose['x'])]
                py = path[states.index(pose['y'])]
                for ob in obstacles:
                    dist = np.hypot(px - ob.center[0], py - ob.center[1])
                    clearance = min(clearance, float(np.min(dist)) - ob.radius - ob.margin)
        return state, (clearance if obstacles else None)


def solve_problem(problem: ap.Problem, constraints: Constraints = Constraints(),
                  intervals: int = 100, controls: str = 'linear',
                  guess: Guess | None = None, terminal_time: float | None = None,
                  t_bounds: tuple[float, float] | None = None) -> CollocationResult:
    """Build and solve one problem (the straight-line guess unless one is given)."""
    nlp = CollocationNLP(problem, constraints, intervals=intervals, controls=controls)
    return nlp.solve(terminal_time=terminal_time, guess=guess, t_bounds=t_bounds)


def result_guess(result: CollocationResult) -> Guess:
    """A solution as a guess for another solve (e.g. at a finer resolution)."""
    controls = result.controls
    if result.control_mode == 'constant':
        controls = np.vstack([controls, controls[-1:]])
    return Guess(result.time, result.states, controls)


def semicircle_guess(t: np.ndarray, terminal_time: float) -> np.ndarray:
    """States (len(t), 3) of the two-semicircle path traversed in time terminal_time.

    Left half-turn of radius 1/4 to (0, 0.5, pi), then right half-turn to (0, 1, 0). For
    terminal_time != pi/2 the same geometry is traversed at uniform non-unit speed (a guess only).
    """
    s = np.asarray(t) * (SEMICIRCLE_TIME / terminal_time)  # arc length along the path
    first = s <= SEMICIRCLE_TIME / 2
    s2 = s - SEMICIRCLE_TIME / 2
    x = np.where(first, np.sin(4 * s) / 4, -np.sin(4 * s2) / 4)
    y = np.where(first, (1 - np.cos(4 * s)) / 4, 0.5 + (1 - np.cos(4 * s2)) / 4)
    theta = np.where(first, 4 * s, np.pi - 4 * s2)
    return np.stack([x, y, theta], axis=-1)


def parking_problem() -> ap.Problem:
    """The paper's parallel parking (free T), as the project's example defines it."""
    return ap.load_problem('parallel_parking')


def parking_guess(terminal_time: float) -> Guess:
    """The two-semicircle path over terminal_time with its piecewise-constant turn rate."""
    t = np.linspace(0.0, terminal_time, 2001)
    u = np.where(t < terminal_time / 2, 1.0, -1.0) * 4 * SEMICIRCLE_TIME / terminal_time
    return Guess(t, semicircle_guess(t, terminal_time), u[:, None])


def parking_nlp(intervals: int = 100, degree: int = 3) -> CollocationNLP:
    """The parking NLP with piecewise-constant controls (the baseline's formulation)."""
    return CollocationNLP(parking_problem(), intervals=intervals, degree=degree,
                          controls='constant')


def solve_parallel_parking(
    intervals: int = 100, degree: int = 3, terminal_time_guess: float | None = None
) -> CollocationResult:
    """Solve the free-time parallel-parking problem by direct collocation, timing build and solve.

    terminal_time_guess defaults to pi/2, the duration of the two-semicircle initial guess.
    """
    t_guess = SEMICIRCLE_TIME if terminal_time_guess is None else float(terminal_time_guess)
    return parking_nlp(intervals, degree).solve(
        terminal_time=t_guess, guess=parking_guess(t_guess), t_bounds=T_BOUNDS)


def resolve_parallel_parking(repeats: int, intervals: int = 100) -> list[CollocationResult]:
    """The parking NLP built once and re-solved ``repeats`` times from the same guess."""
    nlp = parking_nlp(intervals)
    guess = parking_guess(SEMICIRCLE_TIME)
    return [nlp.solve(terminal_time=SEMICIRCLE_TIME, guess=guess, t_bounds=T_BOUNDS)
            for _ in range(repeats)]


if __name__ == '__main__':
    result = solve_parallel_parking()
    print(
        f'casadi {ca.__version__}: {result.status}, T = {result.terminal_time:.6f}, '
        f'E = {result.energy:.6f}, endpoint error = {result.endpoint_error:.2e}, '
        f'iterations = {result.iterations}, build = {result.build_seconds:.3f} s, '
        f'solve = {result.solve_seconds:.3f} s'
    )
    runs = [solve_parallel_parking() for _ in range(5)]
    build = statistics.median(r.build_seconds for r in runs)
    solve = statistics.median(r.solve_seconds for r in runs)
    total = statistics.median(r.build_seconds + r.solve_seconds for r in runs)
    print(
        f'median of 5: build = {build:.3f} s, solve = {solve:.3f} s, build+solve = {total:.3f} s'
    )
    resolved = resolve_parallel_parking(10)
    print(f'built once, re-solved: median solve = '
          f'{statistics.median(r.solve_seconds for r in resolved):.4f} s, '
          f'T = {resolved[-1].terminal_time:.6f}, E = {resolved[-1].energy:.6f}')
