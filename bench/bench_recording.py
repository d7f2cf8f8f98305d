"""Benchmark: how much an MCAP recording slows a plan (the budget is 20 %).

    python bench/bench_recording.py [--repeats 20] [--example parallel_parking]

Times the whole plan of the example without recording (``plan(problem)``), with a no-op
``on_snapshot`` (what the planner itself spends on snapshots), and with a
:class:`~aghf_planner.recording.FlowRecorder` (open + the plan feeding ``on_snapshot`` + finish
and close, into a temporary folder). Runs are interleaved, after one warm-up run of each (the
symbolic model, the typestore and the schemas are cached per process), and the medians are
compared, in wall time and in this process's CPU time (all threads: the recorder's writer
thread too), which other load on the machine disturbs less.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aghf_planner import EXAMPLES, load_problem, plan  # noqa: E402
from aghf_planner.recording import FlowRecorder  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--repeats', type=int, default=20)
    p.add_argument('--example', default='parallel_parking', choices=sorted(EXAMPLES))
    args = p.parse_args()
    problem = load_problem(args.example)

    with tempfile.TemporaryDirectory() as tmp:
        def clocks() -> tuple[float, float]:
            return time.perf_counter(), time.process_time()

        def since(t: tuple[float, float]) -> tuple[float, float]:
            now = clocks()
            return now[0] - t[0], now[1] - t[1]

        def plain() -> tuple[float, float]:
            t = clocks()
            plan(problem)
            return since(t)

        def noop() -> tuple[float, float]:
            t = clocks()
            plan(problem, on_snapshot=lambda snapshot: None)
            return since(t)

        sizes: list[int] = []
        counts: list[int] = []

        def recorded(k: int) -> tuple[float, float]:
            path = Path(tmp) / f'run{k}.mcap'
            t = clocks()
            with FlowRecorder(path, problem) as rec:
                rec.finish(plan(problem, on_snapshot=rec.on_snapshot))
            elapsed = since(t)
            sizes.append(path.stat().st_size)
            counts.append(rec.snapshots)
            path.unlink()
            return elapsed

        plain(), noop(), recorded(-1)  # warm-up: model derivation, schemas, encoders
        runs: dict[str, list[tuple[float, float]]] = {'plain': [], 'noop': [], 'recorded': []}
        for k in range(args.repeats):
            runs['plain'].append(plain())
            runs['noop'].append(noop())
            runs['recorded'].append(recorded(k))

    print(f'{args.example}: median of {args.repeats} interleaved runs '
          f'({statistics.median(counts):.0f} snapshots, '
          f'{statistics.median(sizes) / 1024:.0f} KiB a recording)')
    print(f'{"":34s}{"wall ms":>10s}{"CPU ms":>10s}')
    med = {}
    for name, label in (('plain', 'plan, no recording'),
                        ('noop', 'plan, no-op on_snapshot'),
                        ('recorded', 'plan, recorded to MCAP')):
        med[name] = [statistics.median(r[i] for r in runs[name]) * 1e3 for i in (0, 1)]
        print(f'  {label:32s}{med[name][0]:10.2f}{med[name][1]:10.2f}')
    wall, cpu = ((med['recorded'][i] / med['plain'][i] - 1) * 100 for i in (0, 1))
    print(f'recording overhead: {wall:+.1f} % wall, {cpu:+.1f} % CPU (budget 20 %)')


if __name__ == '__main__':
    main()
