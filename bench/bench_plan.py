"""Benchmark of the planner, in one process and one run; prints Markdown tables for the README.

    python bench/bench_plan.py [--repeats 20] [--quick]

Measures: the parallel-parking free-terminal-time plan (whole plan: flow + polish + extraction +
integrated path, derivation cached) against CasADi + IPOPT direct collocation (degree 3, 100
intervals, free T; build + solve, built once then re-solved, and that re-solve alternated one by
one with the AGHF plan for their ratio, as this VM's speed drifts) on the same problem; the cold
first plan of a new process and the whole CLI process, with the model cache warm and off
(bench/bench_cold.py); both flow forms, the flow alone (no coarse grid) and the paper's runaway
guess T_g = 10; time against grid points and against state dimension.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import aghf_planner as ap  # noqa: E402
from aghf_planner.model import flow_model  # noqa: E402
from bench.bench_cold import cold  # noqa: E402


def double_integrators(k: int) -> dict:
    """k independent double integrators (n = 2k states, k controls): a well-posed family."""
    states = [f'{c}{i}' for i in range(k) for c in ('p', 'v')]
    inputs = [[1 if (r % 2 and r // 2 == j) else 0 for j in range(k)] for r in range(2 * k)]
    return {'name': f'double_integrators_{k}', 'states': states,
            'controls': [f'a{i}' for i in range(k)],
            'drift': [states[r + 1] if r % 2 == 0 else 0 for r in range(2 * k)],
            'inputs': inputs}


def integrator_chain(n: int) -> dict:
    """An n-fold chain of integrators with one control (n states)."""
    states = [f'q{i}' for i in range(n)]
    return {'name': f'integrator_chain_{n}', 'states': states, 'controls': ['u'],
            'drift': states[1:] + [0], 'inputs': [[0]] * (n - 1) + [[1]]}


def median_time(fn, repeats: int) -> tuple[float, object]:
    """Median wall time of ``fn()`` over ``repeats`` calls, and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def parking(repeats: int) -> dict:
    problem = ap.load_problem('parallel_parking')
    flow_model.cache_clear()
    t0 = time.perf_counter()
    ap.plan(problem)
    cold_in_process = time.perf_counter() - t0
    rows = {}
    variants = {'plain': {}, 'preconditioned': {'form': 'preconditioned'},
                'plain, the flow alone (no coarse grid)': {'coarse_grid_points': 0},
                "plain, from the paper's T_g = 10": {},
                'plain, the flow alone from T_g = 10 (runs away, restarted)':
                    {'coarse_grid_points': 0}}
    for name, change in variants.items():
        reps = repeats if name == 'plain' else max(3, repeats // 5)
        p = problem.with_solver(**change)
        if 'T_g = 10' in name:
            p = replace(p, terminal_time=10.0)
        t, r = median_time(lambda p=p: ap.plan(p), reps)
        rows[name] = {'median_s': t, 'T': r.terminal_time, 'E': r.energy,
                      'endpoint_error': r.endpoint_error, 'status': r.status.name,
                      'steps': r.stats['steps'], 'polish': r.stats['polish_iterations'],
                      'stages': ', '.join(st['kind'] for st in r.stats['stages'][1:])}
    return {'cold_in_process_s': cold_in_process, 'forms': rows}


def collocation(repeats: int) -> dict | None:
    """CasADi + IPOPT on parking: build + solve, and the NLP built once and re-solved."""
    try:
        from bench.collocation import resolve_parallel_parking, solve_parallel_parking
    except ImportError as exc:  # casadi is the optional 'bench' extra
        return {'error': str(exc)}
    runs = [solve_parallel_parking() for _ in range(repeats)]
    total = statistics.median(r.build_seconds + r.solve_seconds for r in runs)
    r = runs[-1]
    resolved = resolve_parallel_parking(max(repeats, 10))
    return {'median_s': total, 'build_s': statistics.median(x.build_seconds for x in runs),
            'solve_s': statistics.median(x.solve_seconds for x in runs),
            'T': r.terminal_time, 'E': r.energy, 'endpoint_error': r.endpoint_error,
            'resolve': {'median_s': statistics.median(x.solve_seconds for x in resolved),
                        'T': resolved[-1].terminal_time, 'E': resolved[-1].energy,
                        'endpoint_error': resolved[-1].endpoint_error,
                        'iterations': resolved[-1].iterations}}


def head_to_head(repeats: int) -> dict | None:
    """The AGHF parking plan and CasADi's re-solve of the NLP built once, alternated one by one
    (this VM's speed drifts by half over minutes; alternating, both see the same drift): the
    medians and the median of the per-pair ratios."""
    try:
        from bench.collocation import SEMICIRCLE_TIME, T_BOUNDS, parking_guess, parking_nlp
    except ImportError as exc:
        return {'error': str(exc)}
    problem = ap.load_problem('parallel_parking')
    nlp, guess = parking_nlp(), parking_guess(SEMICIRCLE_TIME)
    pairs = []
    for _ in range(max(repeats, 1) + 1):  # the first pair warms both up
        t0 = time.perf_counter()
        plan = ap.plan(problem)
        ours = time.perf_counter() - t0
        solved = nlp.solve(terminal_time=SEMICIRCLE_TIME, guess=guess, t_bounds=T_BOUNDS)
        if not (plan.success and solved.success):
            return {'error': f'a plan failed: AGHF {plan.status.name}, IPOPT {solved.status}'}
        pairs.append((ours, solved.solve_seconds))
    pairs = pairs[1:]
    return {'pairs': len(pairs), 'aghf_s': statistics.median(a for a, _ in pairs),
            'resolve_s': statistics.median(b for _, b in pairs),
            'ratio': statistics.median(b / a for a, b in pairs)}


def grid_scaling(points: list[int], repeats: int) -> list[dict]:
    out = []
    for N in points:
        p = ap.load_problem('parallel_parking').with_solver(grid_points=N)
        t, r = median_time(lambda p=p: ap.plan(p), repeats)
        out.append({'N': N, 'median_s': t, 'T': r.terminal_time, 'E': r.energy,
                    'status': r.status.name})
    return out


def dimension_scaling(dims: list[int], repeats: int) -> list[dict]:
    """Plan time against n for k = n/2 double integrators (rest to rest, p_i: 0 -> 1 in
    T = 1, E = 12 k) and for n-fold integrator chains (q0: 0 -> 1 in T = 1)."""
    out = []
    for n in dims:
        row = {'n': n}
        for label, system, goal in (
            ('pairs', double_integrators(n // 2), [1.0, 0.0] * (n // 2)),
            ('chain', integrator_chain(n), [1.0] + [0.0] * (n - 1)),
        ):
            problem = ap.load_problem({'system': system, 'start': [0.0] * n, 'goal': goal,
                                       'terminal_time': 1.0})
            ap.plan(problem)
            t, r = median_time(lambda p=problem: ap.plan(p), repeats)
            row[label] = {'median_s': t, 'E': r.energy, 'endpoint_error': r.endpoint_error,
                          'status': r.status.name}
        out.append(row)
    return out


def main() -> None:
    ap_ = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap_.add_argument('--repeats', type=int, default=20)
    ap_.add_argument('--quick', action='store_true', help='fewer repeats and sizes')
    ap_.add_argument('--json', type=Path, help='also write the numbers as JSON')
    args = ap_.parse_args()
    reps = 3 if args.quick else args.repeats
    results = {'parking': parking(reps), 'cold': cold(3 if args.quick else 7),
               'collocation': collocation(3 if args.quick else 5),
               'head_to_head': head_to_head(5 if args.quick else 4 * args.repeats)}
    results['grid'] = grid_scaling([50, 100, 200, 400, 800, 1600], max(3, reps // 4))
    results['dimension'] = dimension_scaling([2, 4, 6, 8, 10, 12], max(3, reps // 4))
    plain = results['parking']['forms']['plain']
    col = results['collocation']
    print('## Parallel parking, free terminal time (lambda = 1000, N = 100)\n')
    print('| method | median time | T | E | endpoint error | notes |')
    print('|---|---|---|---|---|---|')
    for name, row in results['parking']['forms'].items():
        print(f"| AGHF, {name} | {row['median_s'] * 1e3:.1f} ms | {row['T']:.4f} | "
              f"{row['E']:.4f} | {row['endpoint_error']:.2e} | {row['status']}, "
              f"{row['steps']} flow steps, {row['polish']} Newton, stages: "
              f"{row['stages'] or '-'} |")
    if col and 'median_s' in col:
        print(f"| CasADi + IPOPT collocation (build + solve) | {col['median_s'] * 1e3:.1f} ms | "
              f"{col['T']:.4f} | {col['E']:.4f} | {col['endpoint_error']:.1e} | "
              f"build {col['build_s'] * 1e3:.0f} ms, solve {col['solve_s'] * 1e3:.0f} ms |")
        res = col['resolve']
        print(f"| CasADi + IPOPT collocation (built once, re-solved) | "
              f"{res['median_s'] * 1e3:.1f} ms | {res['T']:.4f} | {res['E']:.4f} | "
              f"{res['endpoint_error']:.1e} | same NLP and guess, {res['iterations']} "
              f"IPOPT iterations |")
        print(f"\nspeed-up of the AGHF plan over collocation: "
              f"{col['median_s'] / plain['median_s']:.1f}x (build + solve), "
              f"{res['median_s'] / plain['median_s']:.1f}x (re-solve)")
        duel = results['head_to_head']
        if duel and 'ratio' in duel:
            print(f"\nhead to head, one AGHF plan and one CasADi re-solve in turn "
                  f"({duel['pairs']} pairs): AGHF {duel['aghf_s'] * 1e3:.1f} ms, re-solve "
                  f"{duel['resolve_s'] * 1e3:.1f} ms, median ratio {duel['ratio']:.2f}x")
        elif duel:
            print(f"\nhead to head not run: {duel['error']}")
    elif col:
        print(f"\ncollocation baseline not run: {col['error']}")
    print('\n## Cold start (new processes; CPU medians)\n')
    print('| | first plan of a process | `aghf-plan --example parallel_parking -o plan.json` |')
    print('|---|---|---|')
    for mode, row in results['cold'].items():
        print(f"| model cache {mode.replace(' cache', '')} | "
              f"{row['first_plan_cpu_s'] * 1e3:.0f} ms (model: {row['model_source']}) | "
              f"{row['cli_process_cpu_s'] * 1e3:.0f} ms CPU, "
              f"{row['cli_process_wall_s'] * 1e3:.0f} ms wall |")
    print()
    print('## Time against grid points N\n')
    print('| N | median time | ms per 100 points | T | E |')
    print('|---|---|---|---|---|')
    for row in results['grid']:
        print(f"| {row['N']} | {row['median_s'] * 1e3:.1f} ms | "
              f"{row['median_s'] * 1e5 / row['N']:.1f} | {row['T']:.4f} | {row['E']:.4f} |")
    print('\n## Time against state dimension n (fixed T = 1, N = 100)\n')
    print('| n | n/2 double integrators | E (= 6n) | endpoint error | n-chain | chain status |')
    print('|---|---|---|---|---|---|')
    for row in results['dimension']:
        a, c = row['pairs'], row['chain']
        print(f"| {row['n']} | {a['median_s'] * 1e3:.1f} ms | {a['E']:.4g} | "
              f"{a['endpoint_error']:.1e} | {c['median_s'] * 1e3:.1f} ms | {c['status']}, "
              f"error {c['endpoint_error']:.1e} |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=str))


if __name__ == '__main__':
    main()
