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


@dataclass(frozen=True)
class SolverSettings:
    """Settings of one plan; the README's problem-file reference documents each default."""

    penalty: float = 1000.0
    grid_points: int = 100
    s_max: float = 1.0
    form: str = FlowForm.PLAIN.value
    integrator: str = 'BDF'
    rtol: float = 1e-2
    atol: float = 1e-4
    settle_tol: float = 10.0
    polish: bool = True
    polish_tol: float = 1e-8
    polish_max_iter: int = 50
    endpoint_tolerance: float = 0.1
    substeps: int = 1
    snapshots: int = 50

    def as_dict(self) -> dict[str, Any]:
        """The settings as a plain mapping (for plan.json and the recording)."""
        return asdict(self)
