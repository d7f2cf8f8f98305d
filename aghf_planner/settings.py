"""Numerical settings of a plan: one frozen dataclass that the flow, the CLI and the node share."""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass
from typing import Any


class FlowForm(str, enum.Enum):
    """Which right-hand side the flow evolves; both have the same steady states."""

    PLAIN = 'plain'
    PRECONDITIONED = 'preconditioned'


INTEGRATOR_NAMES = ('BDF', 'Radau')
ENFORCE_NAMES = ('multipliers', 'penalty')
"""How the adaptive stages make the curve obey the dynamics: augmented-Lagrangian multiplier
updates at the given penalty (raised only when they stall), or the penalty alone raised tenfold."""
RENAMED = {'endpoint_tolerance': 'tolerance'}
"""Settings that were renamed: the old name is still read."""


@dataclass(frozen=True)
class SolverSettings:
    """Settings of one plan; the README's problem-file reference documents each default."""

    penalty: float = 1000.0
    grid_points: int = 100
    coarse_grid_points: int = 13
    s_max: float = 1.0
    form: str = FlowForm.PLAIN.value
    integrator: str = 'BDF'
    rtol: float = 1e-2
    atol: float = 1e-4
    settle_tol: float = 10.0
    polish: bool = True
    polish_tol: float = 1e-8
    polish_max_iter: int = 50
    tolerance: float = 1e-3
    enforce: str = 'multipliers'
    max_stages: int = 12
    max_grid_points: int = 1600
    max_restarts: int = 4
    substeps: int = 1
    snapshots: int = 50

    def as_dict(self) -> dict[str, Any]:
        """The settings as a plain mapping (for plan.json and the recording)."""
        return asdict(self)
