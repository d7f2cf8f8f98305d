"""The obstacle and bound cases of issue 13 against direct collocation (CasADi + IPOPT).

Each case is planned by the AGHF, then solved by trapezoidal direct collocation with the same
constraints (discs as |p - c|^2 >= (r + margin)^2 at every node, bounds on the nodal controls,
the same boundary values and T), started from the AGHF's path (both are local methods: the
reference is the local optimum of the same basin). Prints E, T, the relative difference of E
and the times (AGHF plan; collocation build + solve, and a re-solve from the same guess).

    python bench/bench_obstacles.py [--intervals 200]
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

import aghf_planner as ap

PARKING = {
    'system': 'unicycle', 'start': [0, 0, 0], 'goal': [0, 1, 0], 'terminal_time': 2.0,
    'obstacles': [{'center': [0.0, 0.5], 'radius': 0.2, 'margin': 0.05}]}
CASES = {
    'parking around a disc, T = 2': PARKING,
    'the same, penalty 1e4': {**PARKING, 'solver': {'penalty': 1e4}},
    'the same, free T (from T_g = 2)': {**PARKING, 'free_terminal_time': True},
    'the same, u in [-8, 8]': {**PARKING, 'control_bounds': 8.0},
    'the same, u in [-8, 8], penalty 1e5': {**PARKING, 'control_bounds': 8.0,
                                            'solver': {'penalty': 1e5}},
    'dynamic unicycle through a gap': {
        'system': 'dynamic_unicycle', 'start': [0, 0.8, 0, 0, 0], 'goal': [3, 0.8, 0, 0, 0],
        'terminal_time': 4.0,
        'obstacles': [{'center': [1.5, 1.3], 'radius': 0.7, 'margin': 0.05},
                      {'center': [1.5, -0.1], 'radius': 0.4, 'margin': 0.05}]},
    'double integrator, u in [-1, 1]': {
        'system': 'double_integrator', 'start': [0, 0], 'goal': [1, 0], 'terminal_time': 2.2,
        'control_bounds': 1.0},
}

DYNAMICS = {
    'unicycle': lambda x, u: ca.vertcat(ca.cos(x[2]), ca.sin(x[2]), u[0]),
    'dynamic_unicycle': lambda x, u: ca.vertcat(x[3] * ca.cos(x[2]), x[3] * ca.sin(x[2]), x[4],
                                                u[0], u[1]),
    'double_integrator': lambda x, u: ca.vertcat(x[1], u[0]),
}


def collocation(case: dict, guess: ap.PlanResult, intervals: int):
    """Trapezoidal collocation of ``case`` from the AGHF plan ``guess``: (E, T, build, solve)."""
    t0 = time.perf_counter()
    f = DYNAMICS[case['system']]
    n, m = guess.states.shape[1], guess.controls.shape[1]
    K = intervals
    opti = ca.Opti()
    X = opti.variable(n, K + 1)
    U = opti.variable(m, K + 1)
    free_t = case.get('free_terminal_time', False)
    T = opti.variable() if free_t else case['terminal_time']
    h = T / K
    energy = 0
    for k in range(K):
        fk, fk1 = f(X[:, k], U[:, k]), f(X[:, k + 1], U[:, k + 1])
        opti.subject_to(X[:, k + 1] == X[:, k] + h / 2 * (fk + fk1))
        energy += h / 2 * (ca.sumsqr(U[:, k]) + ca.sumsqr(U[:, k + 1]))
    opti.subject_to(X[:, 0] == case['start'])
    opti.subject_to(X[:, K] == case['goal'])
    for d in case.get('obstacles', []):
        c, r = d['center'], d['radius'] + d['margin']
        opti.subject_to((X[0, :] - c[0]) ** 2 + (X[1, :] - c[1]) ** 2 >= r**2)
    bounds = case.get('control_bounds')
    if bounds is not None:
        opti.subject_to(opti.bounded(-bounds, U, bounds))
    if free_t:
        opti.subject_to(opti.bounded(0.1, T, 20.0))
        opti.set_initial(T, guess.terminal_time)
    s = np.linspace(0, 1, K + 1)
    tg = guess.time / guess.time[-1]
    opti.set_initial(X, np.array([np.interp(s, tg, guess.states[:, i]) for i in range(n)]))
    opti.set_initial(U, np.array([np.interp(s, tg, guess.controls[:, j]) for j in range(m)]))
    opti.minimize(energy)
    opti.solver('ipopt', {'print_time': False, 'ipopt.print_level': 0, 'ipopt.sb': 'yes',
                          'ipopt.tol': 1e-9})
    build = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = opti.solve()
    solve = time.perf_counter() - t1
    t2 = time.perf_counter()
    opti.solve()
    resolve = time.perf_counter() - t2
    T_value = float(sol.value(T)) if free_t else case['terminal_time']
    return float(sol.value(energy)), T_value, build, solve, resolve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--intervals', type=int, default=200)
    args = parser.parse_args()
    print('| case | AGHF E | AGHF T | clearance | AGHF s | collocation E | T | dE | '
          'build + solve s | re-solve s |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for name, case in CASES.items():
        t0 = time.perf_counter()
        r = ap.plan(case)
        seconds = time.perf_counter() - t0
        E, T, build, solve, resolve = collocation(case, r, args.intervals)
        clearance = r.stats.get('clearance')
        print(f'| {name} | {r.energy:.4f} | {r.terminal_time:.4f} | '
              f'{"-" if clearance is None else f"{clearance:.4f}"} | {seconds:.2f} | '
              f'{E:.4f} | {T:.4f} | {100 * (r.energy - E) / E:+.2f} % | '
              f'{build + solve:.2f} | {resolve:.2f} |')


if __name__ == '__main__':
    main()
