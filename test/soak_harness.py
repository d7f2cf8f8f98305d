"""The soak of the planner node: N clients at once, each a process with its own rclpy context,
send a mix of valid and invalid requests (service and action, cancels and timeouts among them)
for a while; the report says whether every request got a definite answer (BUSY counts) and the
node leaked no threads or open files, with the latency percentiles.

``test/test_soak.py`` runs a short soak through :func:`run_soak`, ``bench/soak.py`` the long one.
Each client is this file run as a script: ``python soak_harness.py INDEX DURATION SEED``.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

from planner_harness import LONG_SOLVER, ROOT, node_stats, parking_request, proc_alive

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_planner.ros_client import ClientError

# The node's parameters for a soak: small limits so that the valid plans are cheap.
NODE_PARAMETERS = {'max_grid_points': 300, 'default_grid_points': 30, 'planning_timeout': 20.0,
                   'queue_size': 2, 'feedback_period': 0.05}
ANSWER_WITHIN = 60.0  # seconds a client waits for one answer before it counts it lost
SETTLE = 10.0  # seconds the node gets to return to its baseline after the load


# --- the request mix (in the clients) -----------------------------------------------------------
# kind: (weight, how it is sent, the answers it may get besides BUSY)
MIX = {
    'plan': (6, 'service', {'NONE'}),
    'unreachable': (1, 'service', {'NOT_CONVERGED'}),
    'timeout': (1, 'service', {'TIMEOUT'}),
    'goal': (2, 'action', {'NONE'}),
    'goal_cancelled': (1, 'action', {'CANCELLED', 'NONE'}),
    'invalid_length': (2, 'service', {'INVALID_REQUEST'}),
    'invalid_nan': (1, 'service', {'INVALID_REQUEST'}),
    'invalid_over_limit': (1, 'service', {'INVALID_REQUEST'}),
    'invalid_yaml': (1, 'service', {'INVALID_REQUEST'}),
    'unknown_system': (1, 'service', {'UNKNOWN_SYSTEM'}),
    'unsafe_expression': (1, 'service', {'INVALID_SYSTEM'}),
}
# Invalid requests are refused before admission: under any load they are never BUSY.
NEVER_BUSY = {kind for kind in MIX if kind.startswith(('invalid', 'unknown', 'unsafe'))}


def make_request(kind: str, rng: random.Random):
    """The request (or goal) of ``kind``."""
    if kind == 'goal':
        return parking_request(PlanMotionAction.Goal, grid_points=30)
    if kind == 'goal_cancelled':  # a plan of seconds, cancelled once accepted
        return parking_request(PlanMotionAction.Goal, **{**LONG_SOLVER, 'grid_points': 300})
    request = parking_request(grid_points=30)
    if kind == 'unreachable':
        request.free_terminal_time, request.terminal_time = False, 1.0
        request.goal = [5.0, 0.0, 0.0]
    elif kind == 'timeout':
        request = parking_request(**{**LONG_SOLVER, 'grid_points': 300})
        request.timeout = 0.05
    elif kind == 'invalid_length':
        field = rng.choice(['start', 'goal', 'start_free', 'goal_free', 'initial_scale'])
        setattr(request, field, [True] * rng.choice([1, 2, 4]) if 'free' in field
                else [0.0] * rng.choice([1, 4, 7]))
    elif kind == 'invalid_nan':
        request.start = [0.0, rng.choice([float('nan'), float('inf'), -float('inf')]), 0.0]
    elif kind == 'invalid_over_limit':
        request.grid_points = NODE_PARAMETERS['max_grid_points'] + rng.randint(1, 10**6)
    elif kind == 'invalid_yaml':
        request.system_definition = 'states: [x, y\ncontrols: {'
    elif kind == 'unknown_system':
        request.system = f'warp_drive_{rng.randint(0, 99)}'
    elif kind == 'unsafe_expression':
        request.system_definition = (
            "{states: [x, y, theta], controls: [u], drift: [\"__import__('os').system('true')\","
            ' sin(theta), 0], inputs: [[0], [0], [1]]}')
        request.start, request.goal = [0.0] * 3, [1.0, 0.0, 0.0]
    return request


def _client(index: int, duration: float, seed: int) -> int:
    """One soak client (its own process): send the mix until ``duration`` is up; print one JSON
    line per request: kind, answer (an error code name, or LOST), latency."""
    import rclpy

    from aghf_planner.ros_client import PlannerClient

    rng = random.Random(seed * 1000 + index)
    kinds = list(MIX)
    weights = [MIX[k][0] for k in kinds]
    rclpy.init()
    client = PlannerClient(node_name=f'aghf_soak_client_{index}')
    try:
        if not client.wait_until_ready(60):
            print(json.dumps({'error': 'the planner was not discovered in 60 s'}))
            return 3
        end = time.monotonic() + duration
        while time.monotonic() < end:
            kind = rng.choices(kinds, weights)[0]
            request = make_request(kind, rng)
            t0 = time.monotonic()
            answer = _send(client, kind, request)
            print(json.dumps({'client': index, 'kind': kind, 'answer': answer,
                              'latency': time.monotonic() - t0}), flush=True)
        return 0
    finally:
        client.destroy()
        rclpy.shutdown()


def _send(client, kind: str, request) -> str:
    """The answer's error code name (BUSY for a rejected goal), LOST when none came."""
    try:
        if MIX[kind][1] == 'service':
            return client.plan(request, wait=ANSWER_WITHIN).error_name
        task = client.plan_async(request)
        if kind == 'goal_cancelled':
            task.cancel()  # sent once the goal is accepted
        return task.result(ANSWER_WITHIN).error_name
    except ClientError:  # no answer within ANSWER_WITHIN, or the node went away
        return 'LOST'


# --- the soak (in the parent) --------------------------------------------------------------------
def _run_clients(env: dict[str, str], duration: float, clients: int, seed: int
                 ) -> tuple[list[dict[str, Any]], list[str]]:
    procs = [subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), str(i), str(duration), str(seed)],
        env=env, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True) for i in range(clients)]
    records, problems = [], []
    for i, proc in enumerate(procs):
        try:
            out, err = proc.communicate(timeout=duration + ANSWER_WITHIN + 60)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            problems.append(f'client {i} hung and was killed')
        for line in out.splitlines():
            record = json.loads(line)
            if 'error' in record:
                problems.append(f'client {i}: {record["error"]}')
            else:
                records.append(record)
        if proc.returncode != 0:
            problems.append(f'client {i} exited {proc.returncode}: {err.strip()[-500:]}')
    return records, problems


def _settled_stats(pid: int, baseline: dict[str, Any]) -> dict[str, Any]:
    """The node's stats once its threads and files are back to the baseline (or SETTLE s)."""
    deadline = time.monotonic() + SETTLE
    while True:
        stats = node_stats(pid)
        back = stats['threads'] <= baseline['threads'] and stats['fds'] <= baseline['fds']
        if back or time.monotonic() > deadline:
            return stats
        time.sleep(0.2)


def percentiles(values: list[float]) -> dict[str, float]:
    """p50, p90, p99 and max of ``values`` (nearest rank), in seconds."""
    if not values:
        return {}
    ordered = sorted(values)

    def rank(p: float) -> float:
        return ordered[min(len(ordered) - 1, max(0, int(round(p / 100 * len(ordered))) - 1))]

    return {'p50': rank(50), 'p90': rank(90), 'p99': rank(99), 'max': ordered[-1]}


def run_soak(env: dict[str, str], node_pid: int, *, duration: float, clients: int,
             warmup: float = 3.0, seed: int = 0) -> dict[str, Any]:
    """Warm the node up, measure it, soak it with ``clients`` for ``duration`` s, measure it
    again once settled; the report (see :func:`format_report`)."""
    warm_records, warm_problems = _run_clients(env, warmup, clients, seed + 1)
    before = node_stats(node_pid)
    t0 = time.monotonic()
    records, problems = _run_clients(env, duration, clients, seed)
    wall = time.monotonic() - t0
    after = _settled_stats(node_pid, before)
    by_kind: dict[str, Counter] = defaultdict(Counter)
    latency: dict[str, list[float]] = defaultdict(list)
    unexpected = []
    for r in records:
        by_kind[r['kind']][r['answer']] += 1
        if r['answer'] != 'LOST':
            latency[r['kind']].append(r['latency'])
            latency['all'].append(r['latency'])
        allowed = MIX[r['kind']][2] | (set() if r['kind'] in NEVER_BUSY else {'BUSY'})
        if r['answer'] not in allowed:
            unexpected.append(r)
    answers = Counter(r['answer'] for r in records)
    return {
        'duration': duration, 'wall': wall, 'clients': clients,
        'requests': len(records), 'warmup_requests': len(warm_records),
        'answered': len(records) - answers['LOST'], 'lost': answers['LOST'],
        'answers': dict(answers), 'by_kind': {k: dict(v) for k, v in by_kind.items()},
        'by_client': dict(Counter(r['client'] for r in records)),
        'unexpected': unexpected, 'problems': warm_problems + problems,
        'latency': {k: percentiles(v) for k, v in latency.items()},
        'before': before, 'after': after,
        'node_alive': proc_alive(node_pid),
    }


def format_report(report: dict[str, Any]) -> str:
    """The report as Markdown: the counts, the latency table and the node's resources."""
    lines = [
        f"{report['clients']} clients, {report['duration']:g} s ({report['wall']:.1f} s wall): "
        f"{report['requests']} requests, {report['answered']} answered, {report['lost']} lost, "
        f"{len(report['unexpected'])} unexpected answers "
        f"(+ {report['warmup_requests']} in the warm-up)",
        '',
        'answers: ' + ', '.join(f'{k} {v}' for k, v in sorted(report['answers'].items())),
        '',
        '| kind | requests | answers | p50 (s) | p90 (s) | p99 (s) | max (s) |',
        '| --- | ---: | --- | ---: | ---: | ---: | ---: |',
    ]
    for kind in [*MIX, 'all']:
        counts = report['by_kind'].get(kind) if kind != 'all' else report['answers']
        if not counts:
            continue
        p = report['latency'].get(kind, {})
        lines.append(
            f'| {kind} | {sum(counts.values())} | '
            + ', '.join(f'{k} {v}' for k, v in sorted(counts.items())) + ' | '
            + ' | '.join(f'{p[q]:.3f}' if q in p else '-' for q in ('p50', 'p90', 'p99', 'max'))
            + ' |')
    b, a = report['before'], report['after']
    lines += [
        '',
        '| node | before | after |',
        '| --- | ---: | ---: |',
        f"| threads | {b['threads']} | {a['threads']} |",
        f"| open files | {b['fds']} | {a['fds']} |",
        f"| resident memory (MiB) | {b['rss_kb'] / 1024:.1f} | {a['rss_kb'] / 1024:.1f} |",
        f"| solver process memory (MiB) | {b['solver_rss_kb'] / 1024:.1f} | "
        f"{a['solver_rss_kb'] / 1024:.1f} |",
    ]
    for problem in report['problems']:
        lines.append(f'problem: {problem}')
    for r in report['unexpected'][:10]:
        lines.append(f"unexpected: {r['kind']} answered {r['answer']}")
    return '\n'.join(lines)


def soak_ok(report: dict[str, Any]) -> bool:
    """Every request answered as expected, nothing leaked, the node up."""
    b, a = report['before'], report['after']
    return (report['node_alive'] and not report['lost'] and not report['unexpected']
            and not report['problems'] and a['threads'] <= b['threads']
            and a['fds'] <= b['fds'] and report['requests'] > 0)


if __name__ == '__main__':
    index, duration, seed = sys.argv[1:]
    raise SystemExit(_client(int(index), float(duration), int(seed)))
