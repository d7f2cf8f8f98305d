"""Many plans at once: :func:`plan_many` on local processes or any ``concurrent.futures`` executor.

People who build trajectory libraries or data sets plan thousands of problems. Each problem is
one task (a problem is small to send, a plan is tens of milliseconds): by default on a
:class:`~concurrent.futures.ProcessPoolExecutor` of one process per core; any executor that
returns ``concurrent.futures`` futures serves as well, such as a Dask ``distributed`` cluster's
``Client(address).get_executor()`` for more than one machine (``aghf-plan --dask``). Problems
are sent as they are given (mappings are parsed by the worker), a bounded number at a time, and
every problem gets a result: a plan that fails or a bad problem is a failure of that problem, a
worker that dies one of the plans it was running, never of the batch.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, Executor, Future, wait
from typing import Any

from .result import PlanResult, PlanStatus

ProblemLike = Any
"""A :class:`~aghf_planner.Problem`, a problem mapping, an example name, or a
:class:`PlanResult` (a problem that already failed, e.g. a bad line: passed through)."""

IN_FLIGHT_PER_WORKER = 8
"""Tasks kept submitted per worker: enough to keep every worker busy, few enough that results
come back in about the order given and memory stays bounded."""


def plan_many(problems: Iterable[ProblemLike], executor: Executor | None = None, *,
              timeout: float | None = None, workers: int | None = None,
              **solver: Any) -> list[PlanResult]:
    """Plan every problem, in parallel; the results in the order of ``problems``.

    ``executor`` runs the plans (default: a process per core, or ``workers`` processes, shut
    down at the end; an executor given is left running, and ``workers`` then says how many of
    its plans run at once, which sizes the tasks in flight). ``timeout`` bounds each plan's
    seconds; ``solver`` overrides solver settings of every problem, as in
    :func:`aghf_planner.plan`.
    Never raises for a bad problem or a failed plan: its result says what went wrong.
    """
    results: dict[int, PlanResult] = dict(
        iter_plans(problems, executor, timeout=timeout, workers=workers, **solver))
    return [results[i] for i in range(len(results))]


def iter_plans(problems: Iterable[ProblemLike], executor: Executor | None = None, *,
               timeout: float | None = None, workers: int | None = None,
               **solver: Any) -> Iterator[tuple[int, PlanResult]]:
    """``(index, result)`` of every problem, as the plans finish (streaming: ``problems`` may
    be a generator, and at most a few tasks per worker are submitted at any time)."""
    own = executor is None
    if own:
        workers = workers or os.cpu_count() or 1
        executor = _local_pool(workers)
    window = max(IN_FLIGHT_PER_WORKER * (workers or os.cpu_count() or 1), 16)
    pending: dict[Future, int] = {}
    items = enumerate(problems)
    exhausted = False
    try:
        while True:
            while not exhausted and len(pending) < window:
                try:
                    index, problem = next(items)
                except StopIteration:
                    exhausted = True
                    break
                if isinstance(problem, PlanResult):
                    yield index, problem
                    continue
                executor, submitted = _submit(executor, own, workers, problem, timeout, solver)
                if isinstance(submitted, PlanResult):
                    yield index, submitted
                else:
                    pending[submitted] = index
            if not pending:
                return
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                yield pending.pop(future), _outcome(future)
    finally:
        for future in pending:
            future.cancel()
        if own:
            executor.shutdown(wait=True, cancel_futures=True)


def _submit(executor: Executor, own: bool, workers: int | None, problem: ProblemLike,
            timeout: float | None, solver: Mapping[str, Any]
            ) -> tuple[Executor, Future | PlanResult]:
    """Submit one plan: (the executor, its future), or a failed result if the executor takes
    no more work. A pool of our own that broke (a worker died: the plans it was running are
    failures) is replaced by a new one, so that the rest of the batch goes on."""
    try:
        return executor, executor.submit(plan_one, problem, timeout, solver)
    except BrokenExecutor as exc:
        if own:
            executor.shutdown(wait=False, cancel_futures=True)
            return _submit(_local_pool(workers), False, workers, problem, timeout, solver)
        error: RuntimeError = exc
    except RuntimeError as exc:  # shut down
        error = exc
    return executor, failure(PlanStatus.INTERNAL_ERROR, 'internal error: could not submit the '
                             f'plan ({type(error).__name__}: {error})')


def _local_pool(workers: int) -> Executor:
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers)


def in_order(results: Iterable[tuple[int, PlanResult]]) -> Iterator[tuple[int, PlanResult]]:
    """Reorder ``(index, result)`` pairs (indices 0, 1, 2, ... in any order) by index."""
    waiting: dict[int, PlanResult] = {}
    following = 0
    for index, result in results:
        waiting[index] = result
        while following in waiting:
            yield following, waiting.pop(following)
            following += 1


def plan_one(problem: ProblemLike, timeout: float | None, solver: Mapping[str, Any]
             ) -> PlanResult:
    """One task of a batch (runs in the worker): :func:`aghf_planner.plan`."""
    from .planner import plan

    return plan(problem, timeout=timeout, **solver)


def failure(status: PlanStatus, message: str) -> PlanResult:
    """The result of a problem that could not be planned at all."""
    return PlanResult(success=False, status=status, message=message)


def _outcome(future: Future) -> PlanResult:
    """A finished task's result; a task that raised (a worker died, the cluster went away, the
    result could not be sent back) is a failed plan of that problem."""
    if future.cancelled():
        return failure(PlanStatus.CANCELLED, 'cancelled before it ran')
    exc = future.exception()
    if exc is None:
        result = future.result()
        if isinstance(result, PlanResult):
            return result
        exc = TypeError(f'the task returned a {type(result).__name__}, not a PlanResult')
    text = ' '.join(str(exc).split()) or type(exc).__name__
    return failure(PlanStatus.INTERNAL_ERROR, f'internal error: the plan did not come back '
                   f'from its worker ({type(exc).__name__}: {text})')


# --- the batch file format (aghf-plan --batch) ----------------------------------------------
MAX_LINE_BYTES = 1_000_000
"""A line of a batch file may be as long as a problem file may be."""


def read_batch(lines: Iterable[str]) -> Iterator[tuple[int, ProblemLike]]:
    """``(line number, problem)`` for each non-blank line of a JSON-lines batch file.

    A line is a problem mapping (what a problem file holds, as JSON) or an example's name as a
    JSON string; a line that is neither is a failed :class:`PlanResult` saying why, so that a
    bad line is one failed problem of the batch.
    """
    import json

    from .problem import EXAMPLES

    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f'batch line {number}'
        if len(line) > MAX_LINE_BYTES:
            yield number, failure(PlanStatus.INVALID_PROBLEM,
                                  f'{where}: longer than {MAX_LINE_BYTES} characters')
            continue
        try:
            value = json.loads(line)
        except ValueError as exc:
            yield number, failure(PlanStatus.INVALID_PROBLEM, f'{where}: not JSON ({exc})')
            continue
        if isinstance(value, str) and value not in EXAMPLES:
            yield number, failure(PlanStatus.INVALID_PROBLEM, f'{where}: {value[:80]!r} is not '
                                  f'an example (one of {", ".join(sorted(EXAMPLES))})')
        elif not isinstance(value, (str, dict)):
            yield number, failure(PlanStatus.INVALID_PROBLEM, f'{where}: expected a problem '
                                  f'mapping or an example name, got {type(value).__name__}')
        else:
            yield number, value


def result_line(index: int, line: int, problem: ProblemLike, result: PlanResult) -> str:
    """One line of the batch output: the plan.json contents and where the problem came from."""
    import json

    name = problem.get('name') if isinstance(problem, dict) else problem
    data = {'index': index, 'line': line,
            'name': name if isinstance(name, str) else None, **result.to_dict()}
    return json.dumps(data, separators=(',', ':'))
