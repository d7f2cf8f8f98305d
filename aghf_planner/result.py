"""What a plan returns: :class:`PlanResult`, the :class:`Snapshot` of the curve, and
:class:`PlanStatus`. Only numpy: the tools that read results (replay, recording, adapters) import
no solver.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .status import PlanStatus

__all__ = ['PlanResult', 'PlanStatus', 'Snapshot']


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

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able contents (the plan.json format)."""
        def num(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {
            'success': self.success,
            'status': int(self.status),
            'status_name': self.status.name,
            'message': self.message,
            'terminal_time': num(self.terminal_time),
            'energy': num(self.energy),
            'endpoint_error': num(self.endpoint_error),
            'time': self.time.tolist(),
            'states': self.states.tolist(),
            'controls': self.controls.tolist(),
            'state_names': list(self.state_names),
            'control_names': list(self.control_names),
            'action_history': self.action_history.tolist(),
            'solve_seconds': self.solve_seconds,
            'settings': dict(self.settings),
            'curve': self.curve.tolist(),
            'curve_names': list(self.curve_names),
            'stats': dict(self.stats),
        }
