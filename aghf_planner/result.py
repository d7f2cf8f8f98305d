"""What a plan returns: :class:`PlanResult`, the :class:`Snapshot` of the curve, and
:class:`PlanStatus`. Only numpy: the tools that read results (replay, recording, adapters) import
no solver.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .status import PlanStatus

__all__ = ['NS', 'PlanResult', 'PlanStatus', 'Snapshot', 'finite_or_none', 'plan_numbers']

NS = 1_000_000_000
"""Nanoseconds in a second: the stamps of messages and the log times of recordings."""


def finite_or_none(x: float | None) -> float | None:
    """``x`` as a float, or None when it is None, NaN or infinite (JSON has no NaN)."""
    return float(x) if x is not None and math.isfinite(x) else None


def plan_numbers(success: bool, terminal_time: float, energy: float, endpoint_error: float
                 ) -> dict[str, Any]:
    """How a plan ended, spelled the one way every writer spells it (plan.json, the recording's
    summary, the client's JSON): non-finite numbers as None."""
    return {'success': bool(success), 'terminal_time': finite_or_none(terminal_time),
            'energy': finite_or_none(energy), 'endpoint_error': finite_or_none(endpoint_error)}


@dataclass(frozen=True)
class Snapshot:
    """The curve at one value of s, handed to ``on_snapshot`` (the recorder uses it)."""

    s: float
    action: float
    time: np.ndarray
    states: np.ndarray
    terminal_time: float
    stage: int = 0
    """0 during the flow, then the number of the tightening stage (see stages.py)."""
    penalty: float = float('nan')
    """The dynamics penalty of the action at this snapshot."""
    endpoint_error: float = float('nan')
    """The integrated path's endpoint error after this stage (NaN during the flow)."""


@dataclass(frozen=True)
class PlanResult:
    """A plan: the control trajectory in true time, the integrated path, and how it ended.

    ``time`` (K), ``states`` (K x n, the integrated path) and ``controls`` (K x m, linear in
    between) are empty when the plan failed before extraction.
    """

    success: bool
    status: PlanStatus
    message: str
    terminal_time: float = float('nan')
    energy: float = float('nan')
    endpoint_error: float = float('nan')
    time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    controls: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    state_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()
    action_history: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    solve_seconds: float = 0.0
    settings: Mapping[str, Any] = field(default_factory=dict)
    curve: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    curve_names: tuple[str, ...] = ()
    stats: Mapping[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The plan's outcome as plain JSON-able data: the recording's ``/aghf/plan/summary``
        and the head of :meth:`to_dict`."""
        return {
            **plan_numbers(self.success, self.terminal_time, self.energy, self.endpoint_error),
            'status': int(self.status),
            'status_name': self.status.name,
            'message': self.message,
            'solve_seconds': finite_or_none(self.solve_seconds),
        }

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able contents (the plan.json format): :meth:`summary` and the arrays."""
        return {
            **self.summary(),
            'time': self.time.tolist(),
            'states': self.states.tolist(),
            'controls': self.controls.tolist(),
            'state_names': list(self.state_names),
            'control_names': list(self.control_names),
            'action_history': self.action_history.tolist(),
            'settings': dict(self.settings),
            'curve': self.curve.tolist(),
            'curve_names': list(self.curve_names),
            'stats': dict(self.stats),
        }
