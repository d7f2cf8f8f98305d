"""Numerical settings of a plan: one frozen dataclass that the flow, the CLI and the node share."""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields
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
        """The settings as a plain mapping (for plan.json and the recording); every value is a
        scalar, so no copy is needed (``dataclasses.asdict`` deep-copies: 60 us a request)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Bound:
    """The values a setting may take: a closed range (``low`` excluded when ``open_low``), or
    ``choices`` for a string setting; the type is the default's (bool, int, float or str)."""

    low: float = 0.0
    high: float = 0.0
    open_low: bool = False
    choices: tuple[str, ...] = ()


SETTING_BOUNDS: dict[str, Bound] = {
    'penalty': Bound(0.0, 1e12, open_low=True),
    'grid_points': Bound(3, 100_000),
    's_max': Bound(0.0, 1e6, open_low=True),
    'form': Bound(choices=tuple(f.value for f in FlowForm)),
    'integrator': Bound(choices=INTEGRATOR_NAMES),
    'rtol': Bound(0.0, 1.0, open_low=True),
    'atol': Bound(0.0, 1e6, open_low=True),
    'settle_tol': Bound(0.0, 1e12, open_low=True),
    'polish': Bound(),
    'polish_tol': Bound(0.0, 1.0, open_low=True),
    'polish_max_iter': Bound(1, 10_000),
    'tolerance': Bound(0.0, 1e6, open_low=True),
    'enforce': Bound(choices=ENFORCE_NAMES),
    'coarse_grid_points': Bound(0, 100_000),
    'max_stages': Bound(0, 100),
    'max_grid_points': Bound(3, 100_000),
    'max_restarts': Bound(0, 64),
    'substeps': Bound(1, 64),
    'snapshots': Bound(0, 10_000),
}
"""One row per :class:`SolverSettings` field, checked (by ``problem``) before the value is used:
a new setting gets its bound by adding a row here (a test checks every field has one)."""

MAX_PATH_STEPS = 50_000
"""At most this many RK4 steps (``grid_points * substeps``) in the integrated path, which runs
after the flow without a time check: about 18 us a step, so under a second past any timeout."""
