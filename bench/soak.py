"""Soak the planner node: N clients at once, each a process with its own rclpy context, send a
mix of valid and invalid requests (service and action, cancels and timeouts among them) for a
while; every request must get a definite answer (BUSY counts), the node must not leak threads
or open files, and the latency percentiles are reported.

    python bench/soak.py [--duration 180] [--clients 4] [--policy queue] [--json soak.json]

It starts its own node (``test/planner_harness.PlannerProcess``) with DDS on loopback and a
ROS_DOMAIN_ID of its own, and runs the soak of ``test/soak_harness.py`` (which
``test/test_soak.py`` runs in short): it warms the node up, measures it (threads, open files,
resident memory of the node and of its solver process) before and after, and prints a Markdown
table. Exit code 0 when every request was answered as expected and nothing leaked.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))  # bench uses the tests' harness, never the reverse

from conftest import isolated_env  # noqa: E402
from planner_harness import PlannerProcess  # noqa: E402
from soak_harness import NODE_PARAMETERS, format_report, run_soak, soak_ok  # noqa: E402

__all__ = ['isolated_env', 'main']


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--duration', type=float, default=180.0, help='seconds of load (180)')
    p.add_argument('--clients', type=int, default=4, help='concurrent client processes (4)')
    p.add_argument('--policy', choices=('reject', 'queue'), default='queue',
                   help="the node's busy_policy (queue)")
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--json', metavar='FILE', help='write the report as JSON')
    args = p.parse_args(argv)
    env = isolated_env()
    with tempfile.TemporaryDirectory() as folder:
        node = PlannerProcess(env, Path(folder) / 'node.log', busy_policy=args.policy,
                              recording_dir=folder, **NODE_PARAMETERS)
        try:
            report = run_soak(env, node.process.pid, duration=args.duration,
                              clients=args.clients, seed=args.seed)
        finally:
            code = node.stop()
            report_tail = node.output()[-2000:] if code else ''
    report['node_exit'] = code
    print(format_report(report))
    if report_tail:
        print(f'node exit {code}:\n{report_tail}')
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0 if soak_ok(report) and code == 0 else 1


if __name__ == '__main__':
    raise SystemExit(main())
