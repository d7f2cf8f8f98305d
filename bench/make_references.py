"""Reference optima of the problem set in test/data/problems by direct collocation, and the
current planner's answers next to them.

    python bench/make_references.py                    # -> test/data/problems/references.json
    python bench/make_references.py --current-planner  # -> test/data/problems/current_planner.json
    python bench/make_references.py --only chain_3 cartpole_swing   # a subset, merged in
    python bench/make_references.py --compare-only     # planner file against new references

Each problem is solved by bench/collocation.py (CasADi + IPOPT, degree-3 Legendre collocation,
piecewise-linear controls, straight-line guess) at 100 and at 200 intervals; the finer solve is the
reference, the difference of the two E's the collocation error estimate. Free-T problems are also
solved from guesses 0.5x to 8x the T found (once per family of files that differ only in
the guess), to show whether the optimum depends on the guess.
Linear problems (integrator chains, drag, gravity) and the bounded double integrator are checked
against their closed-form optima. The planner pass runs ``aghf_planner.plan(problem,
penalty=1e5, grid_points=400)`` and re-integrates its controls independently (solve_ivp).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import sympy
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq, minimize_scalar

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import aghf_planner as ap  # noqa: E402
from bench.collocation import (  # noqa: E402
    IPOPT_OPTIONS,
    REINTEGRATION_TOL,
    CollocationNLP,
    CollocationResult,
    Constraints,
    load_reference_problem,
    numpy_vector_field,
    result_guess,
)

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / 'test' / 'data' / 'problems'
REFERENCES = PROBLEMS / 'references.json'
CURRENT_PLANNER = PROBLEMS / 'current_planner.json'
COARSE, FINE = 100, 200
GUESS_FACTORS = (0.5, 1.0, 2.0, 4.0, 8.0)
AGREE_RTOL = 1e-4  # two solves find the same optimum when their E agree to this
PLANNER_SETTINGS = {'penalty': 1e5, 'grid_points': 400}
PLANNER_TIMEOUT = 300.0
_GUESS_SWEEPS: dict[tuple, list[dict[str, Any]]] = {}  # one sweep per free-T problem family


def problem_files() -> list[Path]:
    """Every problem file of the set (obstacles/ included), in a stable order."""
    return sorted(PROBLEMS.rglob('*.yaml'))


def summary(result: CollocationResult) -> dict[str, Any]:
    """The numbers of one collocation solve, as JSON."""
    out = {
        'intervals': result.intervals,
        'control_mode': result.control_mode,
        'status': result.status,
        'success': result.success,
        'terminal_time': result.terminal_time,
        'energy': result.energy,
        'endpoint_error': result.endpoint_error,
        'final_state': result.final_state.tolist(),
        'start_state': result.states[0].tolist(),
        'iterations': result.iterations,
        'build_seconds': result.build_seconds,
        'solve_seconds': result.solve_seconds,
        'time_at_bound': result.time_at_bound,
    }
    if result.min_clearance is not None:
        out['min_clearance'] = result.min_clearance
    return out


def linear_model(problem: ap.Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(A, b, B) when xdot = A x + b + B u exactly (constant Jacobians), else None."""
    system = problem.system
    xs = sympy.Matrix(system.symbols)
    drift = sympy.Matrix(system.drift)
    A = drift.jacobian(xs)
    B = sympy.Matrix(system.inputs)
    if A.free_symbols or B.free_symbols:
        return None
    b = drift - A * xs
    if b.free_symbols:
        return None
    return (np.array(A, dtype=float), np.array(b, dtype=float).ravel(), np.array(B, dtype=float))


def linear_energy(model, x0: np.ndarray, x1: np.ndarray, T: float) -> float:
    """Minimum of int |u|^2 from x0 to x1 in time T: d^T W(T)^-1 d (controllability Gramian).

    W' = A W + W A^T + B B^T, z' = A z + b from zero, integrated together (no growing
    exponentials, so long horizons of damped systems stay accurate); d = x1 - e^{AT} x0 - z(T).
    """
    A, b, B = model
    n = len(x0)

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        W, x, z = y[:n * n].reshape(n, n), y[n * n:n * n + n], y[n * n + n:]
        return np.concatenate([(A @ W + W @ A.T + B @ B.T).ravel(), A @ x, A @ z + b])

    y0 = np.concatenate([np.zeros(n * n), x0, np.zeros(n)])
    y = solve_ivp(rhs, (0.0, T), y0, method='DOP853', rtol=1e-12, atol=1e-14).y[:, -1]
    W, free_motion = y[:n * n].reshape(n, n), y[n * n:n * n + n] + y[n * n + n:]
    d = x1 - free_motion
    return float(d @ np.linalg.solve(W, d))


def bounded_double_integrator_energy(distance: float, T: float, bound: float) -> float:
    """Rest-to-rest min-energy double integrator with |a| <= bound: a = sat(beta (T/2 - t))."""

    def a(t: float, beta: float) -> float:
        return float(np.clip(beta * (T / 2 - t), -bound, bound))

    def travelled(beta: float) -> float:  # p(T) with v(T) = 0 by antisymmetry
        return quad(lambda t: (T - t) * a(t, beta), 0.0, T, limit=200, points=[T / 2])[0]

    beta = brentq(lambda b: travelled(b) - distance, 1e-9, 1e6, xtol=1e-14)
    kinks = [T / 2 - bound / beta, T / 2 + bound / beta]
    return quad(lambda t: a(t, beta) ** 2, 0.0, T, limit=200,
                points=[k for k in kinks if 0 < k < T])[0]


def analytic_reference(problem: ap.Problem, constraints: Constraints) -> dict[str, Any] | None:
    """A closed-form optimum where one exists: linear systems, the bounded double integrator."""
    if constraints.obstacles or any(problem.start_free) or any(problem.goal_free):
        return None
    model = linear_model(problem)
    if model is None:
        return None
    x0, x1 = np.array(problem.start), np.array(problem.goal)
    if constraints.control_bounds is not None:
        if problem.system.name != 'double_integrator' or problem.free_terminal_time:
            return None
        (lo, hi), = constraints.control_bounds
        if lo != -hi or x0[1] != 0 or x1[1] != 0:
            return None
        return {'method': 'saturated ramp a = sat(beta (T/2 - t)), bisection on beta',
                'terminal_time': problem.terminal_time,
                'energy': bounded_double_integrator_energy(x1[0] - x0[0],
                                                           problem.terminal_time, hi)}
    if problem.free_terminal_time:
        t_g = problem.terminal_time
        found = minimize_scalar(lambda T: linear_energy(model, x0, x1, T), method='bounded',
                                bounds=(t_g / 20, t_g * 20), options={'xatol': 1e-12})
        return {'method': 'Gramian d^T W(T)^-1 d, minimised over T', 'terminal_time':
                float(found.x), 'energy': float(found.fun)}
    return {'method': 'Gramian d^T W(T)^-1 d', 'terminal_time': problem.terminal_time,
            'energy': linear_energy(model, x0, x1, problem.terminal_time)}


def relative(a: float, b: float) -> float:
    """|a - b| / |b|."""
    return abs(a - b) / abs(b) if b else abs(a - b)


def reference_entry(path: Path) -> dict[str, Any]:
    """Solve one problem file at two resolutions (and from several T guesses when T is free)."""
    problem, constraints = load_reference_problem(path)
    entry: dict[str, Any] = {
        'file': str(path.relative_to(PROBLEMS)),
        'system': problem.system.name,
        'states': list(problem.system.states),
        'controls': list(problem.system.controls),
        'free_terminal_time': problem.free_terminal_time,
        'terminal_time_guess': problem.terminal_time,
        'start_free': list(problem.start_free),
        'goal_free': list(problem.goal_free),
        'obstacles': [{'center': list(o.center), 'radius': o.radius, 'margin': o.margin}
                      for o in constraints.obstacles],
        'control_bounds': (None if constraints.control_bounds is None
                           else [list(b) for b in constraints.control_bounds]),
    }
    notes = []
    coarse = CollocationNLP(problem, constraints, intervals=COARSE).solve()
    fine_nlp = CollocationNLP(problem, constraints, intervals=FINE)
    fine = fine_nlp.solve()
    if problem.free_terminal_time and coarse.success and not coarse.time_at_bound:
        # The fine reference continues the coarse optimum (same branch); the fine solve from
        # the file's own guess is kept beside it, since a far guess may leave the branch.
        own = fine
        fine = fine_nlp.solve(terminal_time=coarse.terminal_time, guess=result_guess(coarse))
        entry['fine_from_own_guess'] = summary(own)
        if not own.success or relative(own.energy, fine.energy) > AGREE_RTOL:
            notes.append("the 200-interval solve from the file's own guess finds another "
                         'point (see fine_from_own_guess); the reference continues the '
                         '100-interval optimum')
    entry['reference'] = summary(fine)
    entry['coarse'] = summary(coarse)
    entry['collocation_error'] = {
        'energy_coarse': coarse.energy, 'energy_fine': fine.energy,
        'relative': relative(coarse.energy, fine.energy),
        'terminal_time_relative': relative(coarse.terminal_time, fine.terminal_time),
    }
    if not (coarse.success and fine.success):
        notes.append('a collocation solve did not succeed')
    if entry['collocation_error']['relative'] > 1e-3:
        notes.append('coarse and fine collocation differ by more than 0.1 % in E '
                     '(another local optimum, or discretisation error)')
    if fine.time_at_bound:
        notes.append('free T ended on its bound: no interior optimum from this guess')
    if problem.free_terminal_time:
        family = (problem.system, problem.start, problem.goal, problem.start_free,
                  problem.goal_free, constraints)
        if family not in _GUESS_SWEEPS:
            runs = []
            for factor in GUESS_FACTORS:
                t_g = factor * fine.terminal_time
                r = fine_nlp.solve(terminal_time=t_g)
                runs.append({'factor': factor, 'terminal_time_guess': t_g,
                             'terminal_time': r.terminal_time, 'energy': r.energy,
                             'status': r.status, 'iterations': r.iterations,
                             'time_at_bound': r.time_at_bound})
            _GUESS_SWEEPS[family] = runs
        runs = entry['guesses'] = _GUESS_SWEEPS[family]
        entry['guesses_agree'] = all(
            r['status'] == 'Solve_Succeeded' and relative(r['energy'], fine.energy) < AGREE_RTOL
            for r in runs)
        if not entry['guesses_agree']:
            notes.append('collocation from some T guesses finds another optimum (see guesses)')
    if constraints.obstacles or constraints.control_bounds is not None:
        free = CollocationNLP(problem, intervals=FINE).solve()  # the constraints' effect
        entry['unconstrained'] = {'terminal_time': free.terminal_time, 'energy': free.energy,
                                  'status': free.status}
        if relative(free.energy, fine.energy) < 1e-3:
            notes.append('the constraints are not active: E equals the unconstrained E')
    analytic = analytic_reference(problem, constraints)
    if analytic is not None:
        analytic['relative_error_of_reference'] = relative(fine.energy, analytic['energy'])
        entry['analytic'] = analytic
        if analytic['relative_error_of_reference'] > 1e-5:
            notes.append('the reference differs from the closed form by more than 1e-5')
    entry['notes'] = notes
    return entry


def independent_endpoint(problem: ap.Problem, result) -> tuple[list[float], float]:
    """Re-integrate a plan's controls (linear between its samples) with solve_ivp."""
    f = numpy_vector_field(problem.system)
    t, u = np.asarray(result.time), np.asarray(result.controls)
    state = np.asarray(result.states[0], dtype=float)
    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        if h <= 0:
            continue
        sol = solve_ivp(
            lambda s, z, k=k, h=h: f(z, u[k] + (u[k + 1] - u[k]) * (s / h)),
            (0.0, h), state, method='DOP853', **REINTEGRATION_TOL)
        state = sol.y[:, -1]
    fixed = ~np.array(problem.goal_free)
    error = float(np.max(np.abs(state - np.array(problem.goal))[fixed])) if fixed.any() else 0.0
    return state.tolist(), error


def planner_entry(path: Path) -> dict[str, Any]:
    """The current planner's answer (penalty 1e5, 400 grid points), re-integrated independently."""
    problem, constraints = load_reference_problem(path)
    t0 = time.perf_counter()
    result = ap.plan(problem, timeout=PLANNER_TIMEOUT, **PLANNER_SETTINGS)
    seconds = time.perf_counter() - t0
    entry: dict[str, Any] = {
        'file': str(path.relative_to(PROBLEMS)), 'settings': PLANNER_SETTINGS,
        'status': result.status.name, 'success': result.success, 'message': result.message,
        'seconds': seconds,
        'constraints_ignored': bool(constraints.obstacles or constraints.control_bounds),
    }
    if result.time is None or len(result.time) == 0:
        return entry
    final, error = independent_endpoint(problem, result)
    entry.update({
        'terminal_time': result.terminal_time, 'energy': result.energy,
        'endpoint_error': result.endpoint_error, 'independent_endpoint_error': error,
        'final_state': final,
    })
    return entry


def compare(entry: dict[str, Any], reference: dict[str, Any] | None) -> dict[str, Any]:
    """A planner entry with its relative E and T against the reference, and the 1 % verdict."""
    if reference is None or not math.isfinite(entry.get('energy', math.nan)):
        return entry
    ref = reference['reference']
    d_energy = (entry['energy'] - ref['energy']) / ref['energy']
    return {
        **entry,
        'reference_energy': ref['energy'],
        'reference_terminal_time': ref['terminal_time'],
        'energy_relative_to_reference': d_energy,
        'terminal_time_relative_to_reference':
            (entry['terminal_time'] - ref['terminal_time']) / ref['terminal_time'],
        'within_1_percent': bool(entry['success'] and abs(d_energy) <= 0.01
                                 and entry['independent_endpoint_error'] <= 0.01),
    }


def write(path: Path, key: str, entries: dict[str, Any], meta: dict[str, Any]) -> None:
    """Merge entries into the JSON file (so --only updates a subset) and write it."""
    data = json.loads(path.read_text()) if path.exists() else {}
    merged = {**data.get(key, {}), **entries}
    data = {'meta': meta, key: dict(sorted(merged.items()))}
    path.write_text(json.dumps(data, indent=1) + '\n')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', nargs='*', help='problem names (file stems) to run')
    parser.add_argument('--current-planner', action='store_true',
                        help='run the current planner instead and write current_planner.json')
    parser.add_argument('--compare-only', action='store_true',
                        help='recompute current_planner.json against references.json, no plans')
    args = parser.parse_args()
    if args.compare_only:
        refs = json.loads(REFERENCES.read_text())['problems']
        data = json.loads(CURRENT_PLANNER.read_text())
        entries = {k: compare(e, refs.get(k)) for k, e in data['problems'].items()}
        write(CURRENT_PLANNER, 'problems', entries, data['meta'])
        return
    files = [p for p in problem_files() if not args.only or p.stem in args.only]
    import casadi

    meta = {
        'command': 'python bench/make_references.py' + (
            ' --current-planner' if args.current_planner else ''),
        'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
    }
    if args.current_planner:
        meta.update({'planner_settings': PLANNER_SETTINGS,
                     'within_1_percent': 'success, |E / E_ref - 1| <= 1 %, independent '
                                         'endpoint error <= 0.01'})
        entries = {}
        for path in files:
            e = entries[path.stem] = planner_entry(path)
            print(f"{path.stem}: {e['status']} T={e.get('terminal_time')} E={e.get('energy')} "
                  f"err={e.get('independent_endpoint_error')} {e['seconds']:.1f} s", flush=True)
        refs = json.loads(REFERENCES.read_text())['problems'] if REFERENCES.exists() else {}
        entries = {k: compare(e, refs.get(k)) for k, e in entries.items()}
        write(CURRENT_PLANNER, 'problems', entries, meta)
        return
    meta.update({'casadi': casadi.__version__, 'degree': 3, 'collocation': 'legendre',
                 'controls': 'piecewise linear', 'intervals': [COARSE, FINE],
                 'ipopt_tol': IPOPT_OPTIONS['ipopt.tol'], 'guess': 'straight line, zero control',
                 'reference': f'the {FINE}-interval solve'})
    entries = {}
    for path in files:
        entries[path.stem] = reference_entry(path)
        ref = entries[path.stem]['reference']
        print(f"{path.stem}: {ref['status']} T={ref['terminal_time']:.6f} "
              f"E={ref['energy']:.8g} err={ref['endpoint_error']:.1e} "
              f"{entries[path.stem]['notes']}", flush=True)
    write(REFERENCES, 'problems', entries, meta)


if __name__ == '__main__':
    main()
