"""Cold start of the planner, each sample a new process; prints Markdown tables for the README.

    python bench/bench_cold.py [--repeats 10] [--json FILE]

Measures, with the model cache warm (the system derived by an earlier process) and with it off
(``AGHF_MODEL_CACHE=off``: every process derives with sympy):

- the first plan of a process: ``plan(parallel_parking)`` timed inside a fresh interpreter
  after its imports (derivation or cache load included);
- the whole ``aghf-plan --example parallel_parking -o plan.json`` process, start to exit;
- the import time of the modules that dominate (``python -X importtime``);
- with ``--node``: the planner node's first and second service requests (round trip, over DDS
  on loopback), sent once the node has been up for :data:`NODE_SETTLE` seconds.

Wall-clock medians, and CPU (user + system) medians, which a loaded machine inflates less.
:func:`cold` returns the numbers, for ``bench/bench_plan.py`` to print in its run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NODE_SETTLE = 5.0

FIRST_PLAN = (
    'import time, json, resource\n'
    'import aghf_planner as ap\n'
    'from aghf_planner import planner\n'
    'p = ap.load_problem("parallel_parking")\n'
    'c0 = time.process_time(); t0 = time.perf_counter(); r = planner.plan(p)\n'
    'print(json.dumps([time.perf_counter() - t0, time.process_time() - c0, r.success,\n'
    '                  r.stats.get("model_source")]))\n'
)
CLI = [sys.executable, '-m', 'aghf_planner.cli', '--example', 'parallel_parking', '--quiet']
MODULES = ('numpy', 'scipy', 'scipy.integrate', 'scipy.sparse', 'scipy.linalg', 'sympy', 'yaml',
           'aghf_planner.model', 'aghf_planner.flow', 'aghf_planner.planner')


def _run(cmd: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    """Wall and CPU seconds of one child process, and its stdout."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout


def _median(rows: list[float]) -> float:
    return statistics.median(rows) if rows else float('nan')


def import_times(env: dict[str, str]) -> dict[str, float]:
    """Cumulative import seconds of the main modules in one ``aghf-plan`` process."""
    proc = subprocess.run([sys.executable, '-X', 'importtime', *CLI[1:], '-o', os.devnull],
                          env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    out: dict[str, float] = {}
    for line in proc.stderr.splitlines():
        parts = line.split('|')
        if len(parts) == 3 and parts[2].strip() in MODULES:
            try:
                out[parts[2].strip()] = int(parts[1]) / 1e6
            except ValueError:
                continue
    return out


def cold(repeats: int = 10) -> dict:
    """First plan of a process and the whole CLI process, cache warm and off (medians)."""
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix='aghf-bench-cache-') as folder:
        os.chmod(folder, 0o700)
        for mode in ('warm cache', 'cache off'):
            env = dict(os.environ, AGHF_MODEL_CACHE=folder if mode == 'warm cache' else 'off')
            _run([sys.executable, '-c', FIRST_PLAN], env)  # fills the cache (and the OS's)
            first = [json.loads(_run([sys.executable, '-c', FIRST_PLAN], env)[2])
                     for _ in range(repeats)]
            with tempfile.TemporaryDirectory() as out:
                cli = [_run([*CLI, '-o', str(Path(out) / 'plan.json')], env)
                       for _ in range(repeats)]
            results[mode] = {
                'first_plan_wall_s': _median([f[0] for f in first]),
                'first_plan_cpu_s': _median([f[1] for f in first]),
                'model_source': first[-1][3],
                'cli_process_wall_s': _median([c[0] for c in cli]),
                'cli_process_cpu_s': _median([c[1] for c in cli]),
                'imports_s': import_times(env),
            }
    return results


def node_first_request(cache: str) -> dict:
    """Round trips of a new node's first two parking requests; ``cache``: a folder or 'off'."""
    sys.path.insert(0, str(ROOT / 'test'))
    sys.path.insert(0, str(ROOT / 'bench'))
    from soak import isolated_env

    env = isolated_env()
    env['AGHF_MODEL_CACHE'] = cache
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    import rclpy
    from planner_harness import PlannerClient, PlannerProcess, parking_request

    with tempfile.TemporaryDirectory() as folder:
        node = PlannerProcess(env, Path(folder) / 'node.log')
        rclpy.init()
        client = PlannerClient('aghf_bench_cold_client')
        try:
            client.wait_for_planner(node, timeout=120.0)
            time.sleep(NODE_SETTLE)
            trips = []
            for _ in range(2):
                t0 = time.perf_counter()
                response = client.call(parking_request(), timeout=120.0)
                trips.append(time.perf_counter() - t0)
        finally:
            client.destroy()
            rclpy.shutdown()
            node.stop()
    return {'first_s': trips[0], 'second_s': trips[1], 'error_code': response.error_code}


def python_startup(repeats: int) -> float:
    """Median wall seconds of ``python -c pass`` (the floor of any process)."""
    return _median([_run([sys.executable, '-c', 'pass'], dict(os.environ))[0]
                    for _ in range(repeats)])


def markdown(results: dict, startup: float) -> str:
    """The README table."""
    lines = ['| cold start (new process) | warm cache | cache off |', '|---|---|---|']

    def row(label: str, key: str, scale: float = 1e3, unit: str = 'ms') -> None:
        cells = [f'{results[m][key] * scale:.0f} {unit}' for m in ('warm cache', 'cache off')]
        lines.append(f'| {label} | {" | ".join(cells)} |')

    row('first plan, wall', 'first_plan_wall_s')
    row('first plan, CPU', 'first_plan_cpu_s')
    row('`aghf-plan --example parallel_parking -o plan.json`, wall', 'cli_process_wall_s')
    row('the same, CPU', 'cli_process_cpu_s')
    lines.append(f'| model came from | {results["warm cache"]["model_source"]} | '
                 f'{results["cache off"]["model_source"]} |')
    lines += ['', f'Python start-up alone (`python -c pass`): {startup * 1e3:.0f} ms.', '',
              '| import (cumulative, one process) | warm cache | cache off |', '|---|---|---|']
    for module in MODULES:
        cells = [results[m]['imports_s'].get(module) for m in ('warm cache', 'cache off')]
        shown = ['not imported' if c is None else f'{c * 1e3:.0f} ms' for c in cells]
        lines.append(f'| `{module}` | {" | ".join(shown)} |')
    return '\n'.join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=10)
    parser.add_argument('--json', type=Path, help='also write the numbers as JSON')
    parser.add_argument('--node', action='store_true', help="also the node's first request")
    args = parser.parse_args()
    results = cold(args.repeats)
    startup = python_startup(args.repeats)
    print(markdown(results, startup))
    if args.node:
        with tempfile.TemporaryDirectory(prefix='aghf-bench-cache-') as folder:
            os.chmod(folder, 0o700)
            rows = {'warm cache': (node_first_request(folder), node_first_request(folder))[1],
                    'cache off': node_first_request('off')}
        results['node'] = rows
        print('\n| node, a service request (round trip) | warm cache | cache off |\n'
              '|---|---|---|')
        for key, label in (('first_s', 'first request'), ('second_s', 'second request')):
            print(f'| {label} | {rows["warm cache"][key] * 1e3:.0f} ms | '
                  f'{rows["cache off"][key] * 1e3:.0f} ms |')
    print(f'\n(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)')
    if args.json:
        args.json.write_text(json.dumps({'cold': results, 'python_startup_s': startup},
                                        indent=1))


if __name__ == '__main__':
    main()
