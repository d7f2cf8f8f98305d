"""The problem set of test/data/problems with default settings: accuracy and the cost of the
adaptive stages, in one run; prints a Markdown table for the README.

    python bench/bench_accuracy.py [--repeats 3]

For each problem: status, E against the direct-collocation reference (references.json, made by
bench/make_references.py), the integrated endpoint error, the stages the plan took, and the warm
plan time with the stages (default) against the same plan with no stage (``max_stages: 0``,
which reports the miss instead of removing it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import aghf_planner as ap  # noqa: E402

PROBLEMS = ROOT / 'test' / 'data' / 'problems'


def warm_seconds(problem: ap.Problem, repeats: int, **solver) -> tuple[float, ap.PlanResult]:
    """Median wall time of a plan whose model is already derived, and the last result."""
    result = ap.plan(problem, **solver)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = ap.plan(problem, **solver)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    refs = json.loads((PROBLEMS / 'references.json').read_text())['problems']
    print('| problem | status | E | E ref | dE | endpoint error | stages | '
          'time | time without stages |')
    print('|---|---|---|---|---|---|---|---|---|')
    worst = 0.0
    for path in sorted(PROBLEMS.glob('*.yaml')):
        problem = ap.load_problem(path)
        ref = refs[path.stem]['reference']
        t, r = warm_seconds(problem, args.repeats)
        t0, _ = warm_seconds(problem, args.repeats, max_stages=0)
        d_e = (r.energy - ref['energy']) / ref['energy']
        worst = max(worst, abs(d_e))
        kinds = ', '.join(s['kind'] for s in r.stats['stages'][1:]) or '-'
        print(f'| {path.stem} | {r.status.name} | {r.energy:.6g} | {ref["energy"]:.6g} | '
              f'{100 * d_e:+.2f} % | {r.endpoint_error:.1e} | {kinds} | {1e3 * t:.0f} ms | '
              f'{1e3 * t0:.0f} ms |')
    print(f'\nworst |dE| = {100 * worst:.2f} %')


if __name__ == '__main__':
    main()
