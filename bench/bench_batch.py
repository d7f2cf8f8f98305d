"""Throughput of batches: plans per second in one process against plan_many on local processes
(and optionally a Dask LocalCluster); prints a Markdown table for the README.

    python bench/bench_batch.py [--problems 48] [--workers 1 2] [--dask] [--json FILE]

The batch is a small trajectory library: the parallel-parking problem (free T, N = 100) to
goals spread over ``y`` in [0.6, 1.4] and ``theta`` in [-0.3, 0.3]. Every mode plans the same
batch, models derived beforehand (the disk cache warm), and the wall time includes starting
and ending the pool. CPU per plan counts this process and the pool's workers (not Dask's), so
it shows the cost of spreading a batch even on a machine that others load. Each mode's results
are checked against the serial ones.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import aghf_planner as ap  # noqa: E402
from aghf_planner.problem import EXAMPLES  # noqa: E402


def library(count: int) -> list[dict]:
    """``count`` parking problems to different goals (plain mappings, as a batch file has)."""
    base = EXAMPLES['parallel_parking']
    rng = np.random.default_rng(0)
    return [dict(base, name=f'parking_{i}',
                 goal=[0.0, float(rng.uniform(0.6, 1.4)), float(rng.uniform(-0.3, 0.3))])
            for i in range(count)]


def _cpu() -> float:
    """CPU seconds of this process and of its children that ended (pool workers, once shut)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def timed(run) -> tuple[float, float, list]:
    """Wall and CPU seconds of ``run()`` (CPU: this process and the workers it ended)."""
    c0, t0 = _cpu(), time.perf_counter()
    results = run()
    return time.perf_counter() - t0, _cpu() - c0, results


def same(results: list, reference: list) -> bool:
    """Same statuses and energies (to 1e-9) as the reference results."""
    return len(results) == len(reference) and all(
        a.status == b.status and (np.isclose(a.energy, b.energy, rtol=1e-9, atol=0.0)
                                  or (np.isnan(a.energy) and np.isnan(b.energy)))
        for a, b in zip(results, reference))


def bench(count: int, workers: list[int], dask: bool) -> list[dict]:
    problems = library(count)
    ap.plan(problems[0])  # the model in memory (and on disk for the workers)
    rows = []
    seconds, cpu, reference = timed(lambda: [ap.plan(p) for p in problems])
    rows.append({'mode': 'one process, plan() in a loop', 'seconds': seconds, 'cpu_s': cpu})
    for k in workers:
        seconds, cpu, results = timed(lambda k=k: ap.plan_many(problems, workers=k))
        rows.append({'mode': f'plan_many, {k} local process{"es" if k > 1 else ""}',
                     'seconds': seconds, 'cpu_s': cpu, 'same': same(results, reference)})
    k = max(workers)
    with ThreadPoolExecutor(k) as pool:
        seconds, cpu, results = timed(lambda: ap.plan_many(problems, pool))
    rows.append({'mode': f'plan_many, {k} threads (for contrast: the GIL)', 'seconds': seconds,
                 'cpu_s': cpu, 'same': same(results, reference)})
    if dask:
        from distributed import Client, LocalCluster

        with LocalCluster(n_workers=k, threads_per_worker=1, processes=True,
                          host='127.0.0.1', dashboard_address='127.0.0.1:0',
                          worker_dashboard_address='127.0.0.1:0',
                          scheduler_kwargs={'dashboard': False}) as cluster, \
                Client(cluster) as client:
            client.run(ap.plan, problems[0])  # workers import the core and load the model
            seconds, _, results = timed(lambda: ap.plan_many(problems, client.get_executor(),
                                                             workers=k))
        rows.append({'mode': f'plan_many, Dask LocalCluster of {k} worker processes',
                     'seconds': seconds, 'cpu_s': None, 'same': same(results, reference)})
    for row in rows:
        row['plans_per_s'] = count / row['seconds']
        row['speedup'] = rows[0]['seconds'] / row['seconds']
    return rows


def markdown(rows: list[dict], count: int) -> str:
    lines = [f'| {count} parking plans (N = 100) | wall | plans/s | vs one process | '
             'CPU per plan | same results |', '|---|---|---|---|---|---|']
    for r in rows:
        same_text = {True: 'yes', False: '**no**', None: '(reference)'}[r.get('same')]
        cpu = '-' if r['cpu_s'] is None else f'{r["cpu_s"] / count * 1e3:.0f} ms'
        lines.append(f'| {r["mode"]} | {r["seconds"]:.2f} s | {r["plans_per_s"]:.1f} | '
                     f'{r["speedup"]:.2f}x | {cpu} | {same_text} |')
    return '\n'.join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--problems', type=int, default=48)
    parser.add_argument('--workers', type=int, nargs='+', default=[1, os.cpu_count() or 1])
    parser.add_argument('--dask', action='store_true', help='also a Dask LocalCluster')
    parser.add_argument('--json', type=Path, help='also write the numbers as JSON')
    args = parser.parse_args()
    rows = bench(args.problems, sorted(set(args.workers)), args.dask)
    print(markdown(rows, args.problems))
    print(f'\n({os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end)')
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == '__main__':
    main()
