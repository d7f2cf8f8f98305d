"""The resource limits of a problem or a request, and the size checks made before any parsing.

One home for every limit: :class:`Limits` holds them (the node sets them from its parameters), the
core checks each once, and ``msg_adapters.errors`` maps :class:`LimitExceededError` to the wire's
INVALID_REQUEST. The number of states is checked by ``systems.system_from_mapping`` and the
solver values by ``problem`` before the system's expressions are parsed; the lengths of a
request's text and array fields here, before any of them is read.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sized
from dataclasses import dataclass

from .errors import LimitExceededError, ProblemError
from .settings import SETTING_BOUNDS
from .systems import MAX_DIMENSION

MAX_NAME_LENGTH = 256
"""A problem's and a system's name, a request's ``system`` and ``frame_id``: never long."""


@dataclass(frozen=True)
class Limits:
    """Resource limits a problem or request must respect, each checked before it costs."""

    max_grid_points: int = 5000
    max_dimension: int = MAX_DIMENSION
    """States of a system; at most ``systems.MAX_DIMENSION`` whatever is asked."""
    max_s_max: float = SETTING_BOUNDS['s_max'].high
    max_terminal_time: float = 1e6
    max_penalty: float = SETTING_BOUNDS['penalty'].high
    max_definition_length: int = 100_000
    """Characters of a request's ``system_definition`` (YAML text)."""
    max_timeout: float = 86_400.0
    """Seconds a request may ask to plan for."""
    max_name_length: int = MAX_NAME_LENGTH
    max_array_length: int = 1024
    """Values of a request's arrays (``start``, the masks, ...): far above any dimension."""


TEXT_LIMITS = {
    'system_definition': 'max_definition_length', 'system': 'max_name_length',
    'frame_id': 'max_name_length', 'name': 'max_name_length', 'system.name': 'max_name_length',
}
"""Which limit bounds a text field; every other field :func:`check_sizes` sees is an array."""


def check_sizes(fields: Mapping[str, Sized], limits: Limits) -> None:
    """Each field's length against its limit (:data:`TEXT_LIMITS`, else ``max_array_length``),
    before any is read: a request over one costs a few len() calls, whatever else it holds."""
    for where, value in fields.items():
        label = TEXT_LIMITS.get(where, 'max_array_length')
        limit, length = getattr(limits, label), len(value)
        if length > limit:
            unit = 'characters' if isinstance(value, str) else 'values'
            raise LimitExceededError(
                f'{where}: {length} {unit} is over the limit {label} = {limit}')


def checked_timeout(value: float, limits: Limits) -> float:
    """A request's timeout in seconds (0: the default), refused when negative, NaN or over
    ``max_timeout``."""
    timeout = float(value)
    if not math.isfinite(timeout) or timeout < 0:
        raise ProblemError(f'timeout: must be positive (or 0 for the node default), got {timeout}')
    if timeout > limits.max_timeout:
        raise LimitExceededError(
            f'timeout: {timeout:g} s is over the limit max_timeout = {limits.max_timeout:g} s')
    return timeout
