"""Derivation time (step S2) of a system with one dense state-dependent input column, n = 4..16.

    python bench/bench_derivation.py [--sizes 4 6 8 10 12 14 16] [--limit 600] [--closed-form]

Every entry of the single input column depends on every state (``1 + sin(sum_j c_j x_j) / 10 *
cos(x_i)``): the case whose closed-form inverse grew without bound. Each n runs in a fresh
process (no sympy cache carried over), timing the symbolic derivation and its compilation
(``model.flow_model``) and reading the process's peak resident memory; prints a Markdown table.
``--closed-form`` forces the symbolic inverse (what such a system got before: for comparison).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))  # bench uses the tests' helpers, never the reverse

from system_zoo import dense_column  # noqa: E402

_CHILD = """
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {root!r})
from aghf_planner import model as model_module
from aghf_planner.model import flow_model
if sys.argv[2] == 'closed':
    model_module.SYMBOLIC_INVERSE_ENTRIES = 10**9
from aghf_planner.systems import complement_columns, system_from_mapping
system = system_from_mapping(json.loads(sys.argv[1]))
columns = complement_columns(system, np.zeros(system.n))
start = time.perf_counter()
model = flow_model(system, False, columns)
seconds = time.perf_counter() - start
print(json.dumps({{'seconds': seconds, 'closed_form': model.closed_form is not None,
                  'rss_mib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""


def measure(n: int, limit: float, closed_form: bool = False) -> dict:
    """One derivation in a fresh process; ``None`` seconds when it ran over ``limit``."""
    definition = dense_column(n)
    size = len(json.dumps(definition))
    try:
        done = subprocess.run([sys.executable, '-c', _CHILD.format(root=str(ROOT)),
                               json.dumps(definition), 'closed' if closed_form else 'auto'],
                              capture_output=True, text=True,
                              timeout=limit, check=True)
    except subprocess.TimeoutExpired:
        return {'n': n, 'bytes': size, 'seconds': None, 'closed_form': None, 'rss_mib': None}
    return {'n': n, 'bytes': size, **json.loads(done.stdout.strip().splitlines()[-1])}


def main() -> None:
    """Measure each size and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sizes', type=int, nargs='+', default=[4, 6, 8, 10, 12, 14, 16])
    parser.add_argument('--limit', type=float, default=600.0, help='seconds per size')
    parser.add_argument('--closed-form', action='store_true', help='force the symbolic inverse')
    args = parser.parse_args()
    print('| n | definition (bytes) | derivation + compilation (s) | inverse | peak RSS (MiB) |')
    print('| ---: | ---: | ---: | --- | ---: |')
    for n in args.sizes:
        row = measure(n, args.limit, args.closed_form)
        seconds = f'{row["seconds"]:.2f}' if row['seconds'] is not None else f'> {args.limit:g}'
        kind = {True: 'closed form', False: 'numeric', None: '-'}[row['closed_form']]
        rss = f'{row["rss_mib"]:.0f}' if row['rss_mib'] is not None else '-'
        print(f'| {n} | {row["bytes"]} | {seconds} | {kind} | {rss} |', flush=True)


if __name__ == '__main__':
    main()
