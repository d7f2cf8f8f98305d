"""``aghf-plan``: plan from a problem file or an example, write plan.json, plots, a recording;
or plan a batch of problems (``--batch``) on local processes or a Dask cluster (``--dask``).

Exit codes: 0 planned, 1 the plan failed (the message says why; for a batch: any plan failed),
2 bad input or usage. Errors are one line on stderr, never a traceback. Modules only some
options need (plotting, recording, process pools, dask) are imported only for those options: a
plain plan of a system in the model cache starts in a fraction of a second.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from .console import ArgumentParser, UsageError, console_main
from .errors import ProblemError
from .limits import Limits
from .planner import plan
from .problem import EXAMPLES, Problem, load_problem
from .result import PlanResult, Snapshot
from .sweep import sweep_terminal_time

if TYPE_CHECKING:
    from concurrent.futures import Executor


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
    p.add_argument('--batch', metavar='PROBLEMS.jsonl',
                   help='plan every problem of a JSON-lines file (a problem mapping or an '
                        'example name per line); -o names the JSON-lines output, one result '
                        'line per problem in input order')
    p.add_argument('--workers', type=int, metavar='N',
                   help='--batch: local worker processes (default: one per core)')
    p.add_argument('--dask', metavar='ADDRESS',
                   help='--batch: run the plans on the Dask distributed scheduler at ADDRESS '
                        '(e.g. tcp://10.0.0.5:8786; needs the dask extra)')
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
    highest = Limits().max_terminal_time
    if t2 > highest:  # as a problem file's terminal_time
        raise UsageError(f'--sweep-terminal-time: T2 = {t2:g} is over the limit {highest:g} s')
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
    if args.timeout is not None and not (args.timeout > 0 and np.isfinite(args.timeout)):
        raise UsageError('--timeout: must be a positive number of seconds')
    if args.batch:
        return run_batch(args)
    if args.workers is not None or args.dask:
        raise UsageError('--workers and --dask go with --batch')
    if bool(args.problem) == bool(args.example):
        raise UsageError('give a problem file or --example NAME (one of the two)')
    sweep = _sweep_spec(args.sweep_terminal_time) if args.sweep_terminal_time else None
    if args.plot:  # the plot extra: a missing one is one line before the plan, not after
        from . import plotting  # noqa: F401
    problem = load_problem(args.example or args.problem)
    result, snapshots = _plan_recorded(problem, args)
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        data = result.to_dict()
        data['problem'] = problem.describe()
        out.write_text(json.dumps(data, indent=1))
    if not args.quiet or not result.success:
        print(summary(result), file=sys.stdout if result.success else sys.stderr)
    points = (sweep_terminal_time(problem, sweep, result, args.timeout)
              if sweep is not None else None)
    if args.plot:
        _plot(problem, result, snapshots, points, args)
    elif points is not None:
        for point in points:
            print(f'T = {point.terminal_time:.4g}  E = {point.energy:.6g}  endpoint error = '
                  f'{point.endpoint_error:.3g}  {"ok" if point.success else "failed"}')
    if points and not any(point.success for point in points):
        print(f'every point of the energy sweep failed; the first: {points[0].message}',
              file=sys.stderr)
        return 1
    return 0 if result.success else 1


def _plan_recorded(problem: Problem, args: argparse.Namespace
                   ) -> tuple[PlanResult, list[Snapshot]]:
    """Plan, keeping the snapshots for --plot and writing them to --mcap."""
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
    return result, snapshots


def _plot(problem: Problem, result: PlanResult, snapshots: list[Snapshot], points,
          args: argparse.Namespace) -> None:
    """The figures of --plot (with the energy sweep's when asked)."""
    from .plotting import plot_energy_sweep, write_plots

    files = write_plots(result, snapshots, args.plot,
                        problem.obstacles.describe(cells=True) if problem.obstacles else ())
    if points is not None:
        files.append(plot_energy_sweep(points, result if problem.free_terminal_time else None,
                                       Path(args.plot) / 'energy_vs_terminal_time.png'))
    if not args.quiet:
        print(f'plots: {", ".join(str(f) for f in files)}')


def run_batch(args: argparse.Namespace) -> int:
    """``--batch``: plan every line of the batch file, write one result line per problem."""
    from .batch import in_order, iter_plans, read_batch, result_line

    for option, given in (('a problem file or --example', args.problem or args.example),
                          ('--plot', args.plot), ('--mcap', args.mcap),
                          ('--sweep-terminal-time', args.sweep_terminal_time)):
        if given:
            raise UsageError(f'--batch: {option} does not go with --batch')
    if not args.output:
        raise UsageError('--batch: give -o OUT.jsonl for the results')
    if args.workers is not None and (args.workers < 1 or args.dask):
        raise UsageError('--workers: a positive number of local processes (not with --dask)')
    source = Path(args.batch)
    with source.open(encoding='utf-8', errors='replace') as file:
        total = sum(1 for line in file if line.strip())
    client = _dask_client(args.dask) if args.dask else None
    executor: Executor | None = client.get_executor() if client is not None else None
    workers = sum(client.nthreads().values()) if client is not None else args.workers
    origins: dict[int, tuple[int, object]] = {}
    failed = 0
    progress = Progress(total, sys.stderr, enabled=not args.quiet)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with source.open(encoding='utf-8', errors='replace') as file, \
                out.open('w', encoding='utf-8') as sink:

            def problems() -> Iterator[object]:
                for index, (line, problem) in enumerate(read_batch(file)):
                    origins[index] = (line, problem)
                    yield problem

            results = iter_plans(problems(), executor, timeout=args.timeout, workers=workers)
            for index, result in in_order(results):
                line, problem = origins.pop(index)
                sink.write(result_line(index, line, problem, result) + '\n')
                failed += not result.success
                progress.update(index + 1, failed)
    finally:
        progress.close()
        if client is not None:
            client.close()
    return 0 if failed == 0 else 1


def _dask_client(address: str):
    """A Dask ``distributed`` client of the scheduler at ``address`` (the dask extra)."""
    try:
        from distributed import Client
    except ImportError:
        raise UsageError('--dask: the dask extra is not installed '
                         '(pip install "aghf_planner[dask]")') from None
    try:
        return Client(address)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise UsageError(f'--dask: cannot connect to {address!r} '
                         f'({" ".join(str(exc).split()) or type(exc).__name__})') from None


class Progress:
    """A progress bar on one line of a terminal (redrawn at most ten times a second), and a
    summary line at the end, terminal or not."""

    WIDTH = 30

    def __init__(self, total: int, stream: TextIO, enabled: bool = True) -> None:
        self.total, self.stream, self.enabled = total, stream, enabled
        self.live = enabled and stream.isatty()
        self.done = self.failed = 0
        self._start = self._drawn = time.monotonic()

    def update(self, done: int, failed: int) -> None:
        """``done`` problems have a result, ``failed`` of them failed."""
        self.done, self.failed = done, failed
        now = time.monotonic()
        if self.live and (now - self._drawn >= 0.1 or done == self.total):
            self._drawn = now
            filled = self.WIDTH * done // max(self.total, 1)
            self.stream.write(f'\r[{"#" * filled}{"." * (self.WIDTH - filled)}] '
                              f'{done}/{self.total}  {failed} failed  '
                              f'{done / max(now - self._start, 1e-9):.1f} plans/s ')
            self.stream.flush()

    def close(self) -> None:
        """End the bar's line and print the summary."""
        if not self.enabled:
            return
        seconds = time.monotonic() - self._start
        self.stream.write(('\n' if self.live else '') + f'{self.done} of {self.total} problems '
                          f'done, {self.failed} failed, in {seconds:.1f} s '
                          f'({self.done / max(seconds, 1e-9):.1f} plans/s)\n')
        self.stream.flush()


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: one line and a non-zero exit on any error."""
    console_main('aghf-plan', run, argv, (ProblemError,))


if __name__ == '__main__':
    main()
