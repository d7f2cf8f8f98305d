"""How a flow or a plan ended: one IntEnum for the whole core (0 converged, positive stopped
early, negative failed)."""

from __future__ import annotations

import enum


class PlanStatus(enum.IntEnum):
    """How a plan ended: 0 converged, positive stopped early, negative failed."""

    CONVERGED = 0
    MAX_S_REACHED = 1
    CANCELLED = 2
    TIMEOUT = 3
    INVALID_PROBLEM = -1
    INVALID_SYSTEM = -2
    DIVERGED = -3
    ENDPOINT_MISSED = -4
    INTERNAL_ERROR = -5
