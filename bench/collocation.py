"""Direct-collocation baseline (CasADi + IPOPT) for unicycle parallel parking, free final time.

The unicycle moves at unit speed, (xdot, ydot, thetadot) = (cos theta, sin theta, u), from
(0, 0, 0) to (0, 1, 0) and minimises E = int_0^T u^2 dt over u and T. The problem has no global
minimum (E -> 0 as T -> infinity with ever larger S-curves), so the initial guess selects the local
optimum. The guess used here is the two-semicircle path (T = pi/2, u = +4 then -4, E = 8 pi), which
lands on the local optimum the AGHF paper reports as T ~ 1.4072, E ~ 21.10. (A PMP shooting
solve started from this solution gives the exact extremal T = 1.406996, E = 21.160663, u(0) = 4;
with 100 piecewise-constant intervals the NLP gives T = 1.406861, E = 21.162920, which converges
to it at O(h^2) as the intervals are refined.)

Formulation: time scaled to [0, 1] with T a decision variable, Legendre collocation on equal
intervals (the layout of CasADi's direct_collocation example), states at the collocation points as
variables and a piecewise-constant control, built as an SX nlpsol (faster to build than Opti).
"""

from __future__ import annotations

import statistics
import time as _time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

START = np.array([0.0, 0.0, 0.0])
GOAL = np.array([0.0, 1.0, 0.0])
T_BOUNDS = (0.1, 10.0)
SEMICIRCLE_TIME = np.pi / 2  # two semicircles of radius 1/4 shift the unicycle sideways by 1
IPOPT_OPTIONS = {
    'ipopt.print_level': 0,
    'print_time': False,
    'ipopt.sb': 'yes',
    'ipopt.tol': 1e-8,
}


@dataclass(frozen=True)
class CollocationResult:
    """Solution of one collocation solve; states and time are on the N+1 interval boundaries."""

    success: bool
    status: str
    terminal_time: float
    energy: float
    endpoint_error: float
    build_seconds: float
    solve_seconds: float
    iterations: int
    time: np.ndarray  # (N+1,)
    states: np.ndarray  # (N+1, 3): x, y, theta
    controls: np.ndarray  # (N,): u, constant on each interval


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


def unicycle(state: ca.SX, u: ca.SX) -> ca.SX:
    """Unit-speed unicycle vector field in physical time."""
    return ca.vertcat(ca.cos(state[2]), ca.sin(state[2]), u)


def reintegrate(terminal_time: float, controls: np.ndarray) -> np.ndarray:
    """Final state from integrating the piecewise-constant control with solve_ivp, per interval."""
    h = terminal_time / len(controls)
    state = START.copy()
    for u in controls:
        sol = solve_ivp(
            lambda _t, z, u=u: [np.cos(z[2]), np.sin(z[2]), u],
            (0.0, h),
            state,
            rtol=1e-10,
            atol=1e-12,
        )
        state = sol.y[:, -1]
    return state


def solve_parallel_parking(
    intervals: int = 100, degree: int = 3, terminal_time_guess: float | None = None
) -> CollocationResult:
    """Solve the free-time parallel-parking problem by direct collocation, timing build and solve.

    terminal_time_guess defaults to pi/2, the duration of the two-semicircle initial guess.
    """
    n = intervals
    t_guess = SEMICIRCLE_TIME if terminal_time_guess is None else float(terminal_time_guess)
    tau, c, d, b = collocation_coefficients(degree)

    build_start = _time.perf_counter()
    t_final = ca.SX.sym('T')
    h = t_final / n
    w: list[ca.SX] = [t_final]
    g: list[ca.SX] = []
    x_k = ca.SX.sym('X_0', 3)
    w.append(x_k)
    boundary_vars = [x_k]
    energy = 0
    for k in range(n):
        u_k = ca.SX.sym(f'U_{k}')
        xc = [ca.SX.sym(f'X_{k}_{j}', 3) for j in range(1, degree + 1)]
        w += [u_k, *xc]
        x_end = d[0] * x_k
        for j in range(1, degree + 1):
            xp = c[0, j] * x_k
            for r in range(degree):
                xp = xp + c[r + 1, j] * xc[r]
            g.append(h * unicycle(xc[j - 1], u_k) - xp)
            x_end = x_end + d[j] * xc[j - 1]
            energy = energy + b[j] * u_k**2 * h
        x_k = ca.SX.sym(f'X_{k + 1}', 3)
        w.append(x_k)
        boundary_vars.append(x_k)
        g.append(x_end - x_k)
    nlp = {'x': ca.vertcat(*w), 'f': energy, 'g': ca.vertcat(*g)}
    solver = ca.nlpsol('collocation', 'ipopt', nlp, IPOPT_OPTIONS)
    build_seconds = _time.perf_counter() - build_start

    # Bounds and initial guess, laid out in the same order as w.
    grid = np.linspace(0.0, 1.0, n + 1)
    u_guess = np.where(grid[:-1] + 0.5 / n < 0.5, 1.0, -1.0) * 4 * SEMICIRCLE_TIME / t_guess
    lbw, ubw, w0 = [T_BOUNDS[0]], [T_BOUNDS[1]], [t_guess]
    lbw += START.tolist()
    ubw += START.tolist()
    w0 += START.tolist()
    for k in range(n):
        lbw.append(-np.inf)
        ubw.append(np.inf)
        w0.append(u_guess[k])
        colloc_t = (grid[k] + tau[1:] / n) * t_guess
        lbw += [-np.inf] * 3 * degree
        ubw += [np.inf] * 3 * degree
        w0 += semicircle_guess(colloc_t, t_guess).ravel().tolist()
        last = k == n - 1
        lbw += GOAL.tolist() if last else [-np.inf] * 3
        ubw += GOAL.tolist() if last else [np.inf] * 3
        w0 += semicircle_guess(np.array([grid[k + 1] * t_guess]), t_guess).ravel().tolist()

    solve_start = _time.perf_counter()
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0, ubg=0)
    solve_seconds = _time.perf_counter() - solve_start
    stats = solver.stats()

    w_opt = np.asarray(sol['x']).ravel()
    per_interval = 1 + 3 * degree + 3
    body = w_opt[4:].reshape(n, per_interval)
    t_opt = float(w_opt[0])
    controls = body[:, 0].copy()
    states = np.vstack([w_opt[1:4], body[:, -3:]])
    endpoint_error = float(np.max(np.abs(reintegrate(t_opt, controls) - GOAL)))
    return CollocationResult(
        success=bool(stats['success']),
        status=str(stats['return_status']),
        terminal_time=t_opt,
        energy=float(sol['f']),
        endpoint_error=endpoint_error,
        build_seconds=build_seconds,
        solve_seconds=solve_seconds,
        iterations=int(stats['iter_count']),
        time=grid * t_opt,
        states=states,
        controls=controls,
    )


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
