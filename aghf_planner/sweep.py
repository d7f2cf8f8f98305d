"""Energy against a fixed terminal time along one family of solutions (the paper's Fig. 3).

Planning each fixed T from the straight line lands in whichever basin that line leads to, so E(T)
jumps between families. :func:`sweep_terminal_time` continues instead: it starts at the T nearest
a seed plan (the free-terminal-time plan, whose T is the family's minimum) and walks outwards in
both directions, each plan warm-started from its neighbour's curve rescaled to the new T.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .planner import plan
from .problem import InitialCurve, Problem
from .result import PlanResult


@dataclass(frozen=True)
class SweepPoint:
    """One fixed-T plan of a sweep."""

    terminal_time: float
    energy: float
    endpoint_error: float
    success: bool
    message: str


def _curve_of(result: PlanResult) -> InitialCurve | None:
    """The plan's flowed curve (its states against true time) as an initial curve."""
    n = len(result.state_names)
    if not result.success or result.curve.shape[0] != len(result.time) or len(result.time) < 2:
        return None
    return InitialCurve(np.asarray(result.time, dtype=float), result.curve[:, :n].copy())


def sweep_terminal_time(problem: Problem, times: Sequence[float],
                        seed: PlanResult | None = None, timeout: float | None = None
                        ) -> list[SweepPoint]:
    """Plan ``problem`` with fixed T at each of ``times`` (sorted), by continuation in T.

    ``seed`` (e.g. the free-T plan) gives the first initial curve, at the T nearest its own;
    without it the walk starts from the smallest T with the problem's own initial curve. A
    failed point is reported and the walk goes on from the last successful curve.
    """
    times = sorted(float(t) for t in times)
    fixed = replace(problem, free_terminal_time=False)
    start = 0 if seed is None or not np.isfinite(seed.terminal_time) else int(
        np.argmin(np.abs(np.array(times) - seed.terminal_time)))
    seed_curve = (_curve_of(seed) if seed is not None else None) or problem.initial_curve
    points: dict[int, SweepPoint] = {}
    start_curve = seed_curve
    for order in (range(start, len(times)), range(start - 1, -1, -1)):
        curve = start_curve
        for i in order:
            r = plan(replace(fixed, terminal_time=times[i], initial_curve=curve),
                     timeout=timeout)
            points[i] = SweepPoint(times[i], r.energy, r.endpoint_error, r.success, r.message)
            curve = _curve_of(r) or curve
            if i == start:
                start_curve = curve
    return [points[i] for i in range(len(times))]
