"""``aghf-plan``: plan from a problem file or an example, write plan.json, plots, a recording.

Exit codes: 0 planned, 1 the plan failed (the message says why), 2 bad input or usage. Errors
are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .console import ArgumentParser, UsageError, console_main
from .errors import ProblemError
from .planner import plan
from .problem import EXAMPLES, load_problem
from .result import PlanResult, Snapshot
from .sweep import sweep_terminal_time


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``aghf-plan``."""
    p = ArgumentParser(
        prog='aghf-plan',
        description='Plan a motion for an affine control system with the affine geometric '
                    'heat flow (AGHF).',
    )
    p.add_argument('problem', nargs='?', help='problem file (YAML)')
    p.add_argument('--example', choices=sorted(EXAMPLES), help='plan a built-in example')
    p.add_argument('-o', '--output', help='write the plan as JSON to this file')
    p.add_argument('--plot', metavar='DIR', help='write PNG figures into DIR')
    p.add_argument('--mcap', metavar='FILE', help='record the s-evolution to this MCAP file')
    p.add_argument('--sweep-terminal-time', metavar='T1:T2:K',
                   help='also plan with fixed T at K values in [T1, T2], by continuation '
                        'in T from the plan (one family of solutions)')
    p.add_argument('--timeout', type=float, help='wall-clock limit of one plan, seconds')
    p.add_argument('--quiet', action='store_true', help='print nothing on success')
    return p


def _sweep_spec(text: str) -> np.ndarray:
    try:
        t1, t2, k = text.split(':')
        t1, t2, k = float(t1), float(t2), int(k)
    except ValueError:
        raise UsageError(f'--sweep-terminal-time: expected T1:T2:K, got {text!r}') from None
    if not (0 < t1 < t2 and np.isfinite(t2) and 2 <= k <= 200):
        raise UsageError('--sweep-terminal-time: need 0 < T1 < T2 and 2 <= K <= 200')
    return np.linspace(t1, t2, k)


def summary(result: PlanResult) -> str:
    """The few lines a person reads after a plan."""
    return (
        f'status: {result.status.name} ({int(result.status)}): {result.message}\n'
        f'T = {result.terminal_time:.6g}  E = {result.energy:.6g}  '
        f'endpoint error = {result.endpoint_error:.3g}  solve = {result.solve_seconds:.3f} s'
        + ''.join(f'  {key} = {result.stats[key]:.3g}' for key in ('clearance', 'min_distance')
                  if result.stats.get(key) is not None)
        + ('  bounds hold' if result.stats.get('bounds_hold') else '')
    )


def run(argv: Sequence[str] | None = None) -> int:
    """The CLI's body; returns the exit code."""
    args = build_parser().parse_args(argv)
    if bool(args.problem) == bool(args.example):
        raise UsageError('give a problem file or --example NAME (one of the two)')
    sweep = _sweep_spec(args.sweep_terminal_time) if args.sweep_terminal_time else None
    if args.timeout is not None and not (args.timeout > 0 and np.isfinite(args.timeout)):
        raise UsageError('--timeout: must be a positive number of seconds')
    if args.plot:  # the plot extra: a missing one is one line before the plan, not after
        from . import plotting  # noqa: F401
    problem = load_problem(args.example or args.problem)
    snapshots: list[Snapshot] = []
    recorder = None
    if args.mcap:
        from .recording import FlowRecorder

        recorder = FlowRecorder(Path(args.mcap), problem)

    def on_snapshot(snap: Snapshot) -> None:
        snapshots.append(snap)
        if recorder is not None:
            recorder.on_snapshot(snap)

    try:
        result = plan(problem, on_snapshot=on_snapshot if (args.plot or recorder) else None,
                      timeout=args.timeout)
        if recorder is not None:
            recorder.finish(result)
    finally:
        if recorder is not None:
            recorder.close()
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        data = result.to_dict()
        data['problem'] = problem.describe()
        out.write_text(json.dumps(data, indent=1))
    if not args.quiet or not result.success:
        print(summary(result), file=sys.stdout if result.success else sys.stderr)
    if args.plot:
        from .plotting import plot_energy_sweep, write_plots

        files = write_plots(result, snapshots, args.plot,
                            problem.obstacles.describe(cells=True) if problem.obstacles else ())
        if sweep is not None:
            points = sweep_terminal_time(problem, sweep, result, args.timeout)
            files.append(plot_energy_sweep(
                points, result if problem.free_terminal_time else None,
                Path(args.plot) / 'energy_vs_terminal_time.png'))
            sweep = None
        if not args.quiet:
            print(f'plots: {", ".join(str(f) for f in files)}')
    if sweep is not None:
        for point in sweep_terminal_time(problem, sweep, result, args.timeout):
            print(f'T = {point.terminal_time:.4g}  E = {point.energy:.6g}  endpoint error = '
                  f'{point.endpoint_error:.3g}  {"ok" if point.success else "failed"}')
    return 0 if result.success else 1


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: one line and a non-zero exit on any error."""
    console_main('aghf-plan', run, argv, (ProblemError,))


if __name__ == '__main__':
    main()
