"""Planning problems: the dataclasses, their validation, the YAML problem file and examples.

Every check names the offending field in a one-line :class:`ProblemError`, the line the CLI
prints and the node sends back.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import LimitExceededError, ProblemError, finite_float, shown, shown_list
from .limits import Limits, check_sizes
from .obstacles import Obstacles, bounds_from_spec, obstacles_from_spec
from .settings import MAX_PATH_STEPS, RENAMED, SETTING_BOUNDS, SolverSettings
from .systems import System, get_system
from .yaml_text import load_user_yaml

PROBLEM_KEYS = frozenset({
    'system', 'start', 'goal', 'start_free', 'goal_free', 'free_terminal_time',
    'terminal_time', 'initial_scale', 'solver', 'initial_curve', 'name',
    'obstacles', 'control_bounds',
})
MAX_FILE_BYTES = 1_000_000


@dataclass(frozen=True)
class InitialCurve:
    """A user's initial curve: K strictly increasing times and a K x n array of states."""

    times: np.ndarray
    states: np.ndarray


@dataclass(frozen=True)
class Problem:
    """One motion-planning problem: system, boundary values and masks, time, settings."""

    system: System
    start: tuple[float, ...]
    goal: tuple[float, ...]
    start_free: tuple[bool, ...]
    goal_free: tuple[bool, ...]
    free_terminal_time: bool
    terminal_time: float
    initial_scale: tuple[float, float] = (1.0, 1.0)
    solver: SolverSettings = field(default_factory=SolverSettings)
    initial_curve: InitialCurve | None = None
    name: str = ''
    obstacles: Obstacles | None = None  # issue 13: keep clear of these (pose coordinates)
    control_bounds: np.ndarray | None = field(default=None, compare=False)  # (m, 2): lo, hi

    def with_solver(self, **changes: Any) -> Problem:
        """A copy with some solver settings changed (and validated)."""
        return replace(self, solver=_solver({**self.solver.as_dict(), **changes}))

    def describe(self) -> dict[str, Any]:
        """The problem as a plain mapping, for plan.json and recordings."""
        return {
            'name': self.name,
            'system': self.system.name,
            'states': list(self.system.states),
            'controls': list(self.system.controls),
            'start': list(self.start),
            'goal': list(self.goal),
            'start_free': list(self.start_free),
            'goal_free': list(self.goal_free),
            'free_terminal_time': self.free_terminal_time,
            'terminal_time': self.terminal_time,
            'initial_scale': list(self.initial_scale),
            'solver': self.solver.as_dict(),
            **({'obstacles': self.obstacles.describe()} if self.obstacles else {}),
            **({'control_bounds': self.control_bounds.tolist()}
               if self.control_bounds is not None else {}),
        }


EXAMPLES: dict[str, dict[str, Any]] = {
    # The paper's case study (section 5) with one change: the guess T_g. The paper's T_g = 10
    # flows, with this discretisation, to another local optimum (a wider loop, lower E, larger
    # T; see the README); T_g = 2 reaches the paper's T = 1.4072, E = 21.10.
    'parallel_parking': {
        'name': 'parallel_parking',
        'system': 'unicycle',
        'start': [0.0, 0.0, 0.0],
        'goal': [0.0, 1.0, 0.0],
        'free_terminal_time': True,
        'terminal_time': 2.0,
        'initial_scale': [1.0, 1.0],
        'solver': {'penalty': 1000.0, 'grid_points': 100, 's_max': 1.0},
    },
    'double_integrator_free_velocity': {
        'name': 'double_integrator_free_velocity',
        'system': 'double_integrator',
        'start': [0.0, 0.0],
        'goal': [1.0, 0.0],
        'goal_free': [False, True],
        'free_terminal_time': False,
        'terminal_time': 1.0,
    },
}


def _vector(value: Any, length: int, where: str) -> tuple[float, ...]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ProblemError(f'{where}: expected a list of {length} numbers')
    if len(value) != length:
        raise ProblemError(f'{where}: expected {length} numbers, got {len(value)}')
    return tuple(finite_float(v, f'{where}[{i}]', ProblemError) for i, v in enumerate(value))


def _mask(value: Any, length: int, where: str) -> tuple[bool, ...]:
    if value is None or (isinstance(value, (Sequence, np.ndarray)) and len(value) == 0):
        return (False,) * length
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ProblemError(f'{where}: expected a list of {length} true/false values')
    if len(value) != length:
        raise ProblemError(f'{where}: expected {length} true/false values, got {len(value)}')
    out = []
    for i, v in enumerate(value):
        if not isinstance(v, (bool, np.bool_)):
            raise ProblemError(f'{where}[{i}]: expected true or false, got {shown(v)}')
        out.append(bool(v))
    return tuple(out)


def _positive(value: Any, where: str, upper: float = math.inf) -> float:
    out = finite_float(value, where, ProblemError)
    if out <= 0:
        raise ProblemError(f'{where}: must be positive, got {out:g}')
    if out > upper:
        raise LimitExceededError(f'{where}: {out:g} is over the limit {upper:g}')
    return out


def _setting(key: str, value: Any, default: Any, high: float = math.inf) -> Any:
    """One solver setting checked against its row of SETTING_BOUNDS and a limit (``high``, the
    lower of the two answers), before it is converted."""
    where, bound = f'solver.{key}', SETTING_BOUNDS[key]
    if isinstance(default, bool):
        if not isinstance(value, (bool, np.bool_)):
            raise ProblemError(f'{where}: expected true or false, got {shown(value)}')
        return bool(value)
    if isinstance(default, str):
        if not isinstance(value, str) or value not in bound.choices:
            raise ProblemError(f'{where}: {shown(value)} is not one of {", ".join(bound.choices)}')
        return value
    if isinstance(default, int):
        integral = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
        if not (integral or (isinstance(value, float) and value.is_integer())):
            raise ProblemError(f'{where}: expected a whole number, got {shown(value)}')
    else:
        value = finite_float(value, where, ProblemError)
    high = min(bound.high, high)
    if value > high:
        number = f'{value:g}' if value < 1e300 else shown(value)  # (an int may be any size)
        raise LimitExceededError(f'{where}: {number} is over the limit {high:g}')
    if value < bound.low or (bound.open_low and value == bound.low):
        relation = 'over' if bound.open_low else 'at least'
        if bound.low == 0 and bound.open_low:
            raise ProblemError(f'{where}: must be positive, got {shown(value)}')
        raise ProblemError(f'{where}: must be {relation} {bound.low:g}, got {shown(value)}')
    return int(value) if isinstance(default, int) else float(value)


def _solver(value: Any, limits: Limits = Limits()) -> SolverSettings:
    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        raise ProblemError('solver: expected a mapping of settings')
    value = {RENAMED.get(k, k): v for k, v in value.items()}
    defaults = SolverSettings()
    known = defaults.as_dict()
    unknown = [k for k in value if not isinstance(k, str) or k not in known]
    if unknown:
        raise ProblemError(f'solver: unknown setting(s) {shown_list(unknown)}; '
                           f'allowed: {", ".join(sorted(known))}')
    highs = {'grid_points': limits.max_grid_points, 'max_grid_points': limits.max_grid_points,
             's_max': limits.max_s_max, 'penalty': limits.max_penalty}
    settings = replace(defaults, **{k: _setting(k, v, known[k], highs.get(k, math.inf))
                                    for k, v in value.items()})
    steps = max(settings.grid_points, settings.max_grid_points) * settings.substeps
    if steps > MAX_PATH_STEPS:
        raise LimitExceededError(
            f'solver.substeps: {settings.substeps} substeps on up to '
            f'{max(settings.grid_points, settings.max_grid_points)} grid points is {steps} steps '
            f'of the integrated path, over the limit {MAX_PATH_STEPS}')
    if settings.max_grid_points > limits.max_grid_points:  # the default refinement, within it
        settings = replace(settings, max_grid_points=limits.max_grid_points)
    return settings


def _initial_curve(value: Any, n: int) -> InitialCurve | None:
    if value is None:
        return None
    if not isinstance(value, Mapping) or set(value) != {'times', 'states'}:
        raise ProblemError('initial_curve: expected a mapping with exactly times and states')
    times = value['times']
    if not isinstance(times, (Sequence, np.ndarray)) or isinstance(times, (str, bytes)):
        raise ProblemError('initial_curve.times: expected a list of numbers')
    if len(times) < 2:
        raise ProblemError('initial_curve.times: expected at least 2 times')
    t = np.array([finite_float(v, f'initial_curve.times[{i}]', ProblemError)
                  for i, v in enumerate(times)])
    if np.any(np.diff(t) <= 0):
        raise ProblemError('initial_curve.times: must be strictly increasing')
    states = value['states']
    if not isinstance(states, (Sequence, np.ndarray)) or len(states) != len(t):
        raise ProblemError(f'initial_curve.states: expected {len(t)} rows, one per time')
    x = np.array([_vector(row, n, f'initial_curve.states[{i}]') for i, row in enumerate(states)])
    return InitialCurve(t, x)


def problem_from_mapping(data: Any, limits: Limits = Limits()) -> Problem:
    """Validate a problem mapping (as in the YAML file) into a :class:`Problem`."""
    if not isinstance(data, Mapping):
        raise ProblemError('problem: expected a mapping with system, start, goal, ...')
    unknown = set(map(str, data)) - PROBLEM_KEYS
    if unknown:
        raise ProblemError(
            f'problem: unknown key(s) {shown_list(unknown)}; '
            f'allowed: {", ".join(sorted(PROBLEM_KEYS))}'
        )
    for key in ('system', 'start', 'goal', 'terminal_time'):
        if key not in data:
            raise ProblemError(f'problem: missing key {key!r}')
    spec = data['system']
    system_name = spec.get('name', '') if isinstance(spec, Mapping) else spec
    names = {'name': data.get('name', ''), 'system.name': system_name}
    check_sizes({k: v for k, v in names.items() if isinstance(v, str)}, limits)
    # The limits first (the states are counted before any expression is parsed): a problem
    # over one is refused at no cost, whatever its other faults.
    solver = _solver(data.get('solver'), limits)
    terminal_time = _positive(data['terminal_time'], 'terminal_time', limits.max_terminal_time)
    system = get_system(spec, limits.max_dimension)
    n = system.n
    ftt = data.get('free_terminal_time', False)
    if not isinstance(ftt, bool):
        raise ProblemError('free_terminal_time: expected true or false')
    scale = data.get('initial_scale')
    if scale is None or (isinstance(scale, (Sequence, np.ndarray)) and len(scale) == 0):
        scale = (1.0, 1.0)
    scale = _vector(scale, 2, 'initial_scale')
    if any(a == 0 for a in scale):
        raise ProblemError('initial_scale: a_g must be non-zero (d tau/dt = a^2 must not vanish)')
    name = data.get('name', '')
    if not isinstance(name, str):
        raise ProblemError('name: expected a string')
    return Problem(
        system=system,
        start=_vector(data['start'], n, 'start'),
        goal=_vector(data['goal'], n, 'goal'),
        start_free=_mask(data.get('start_free'), n, 'start_free'),
        goal_free=_mask(data.get('goal_free'), n, 'goal_free'),
        free_terminal_time=ftt,
        terminal_time=terminal_time,
        initial_scale=scale,
        solver=solver,
        initial_curve=_initial_curve(data.get('initial_curve'), n),
        name=name,
        obstacles=obstacles_from_spec(data.get('obstacles'), tuple(system.pose_map())),
        control_bounds=bounds_from_spec(data.get('control_bounds'), system.m),
    )


def load_problem(source: str | os.PathLike | Mapping[str, Any], limits: Limits = Limits()
                 ) -> Problem:
    """A :class:`Problem` from a YAML file path, YAML text, an example name or a mapping.

    Raises :class:`ProblemError` (only) with a one-line message naming the problem.
    """
    if isinstance(source, Mapping):
        return problem_from_mapping(source, limits)
    if isinstance(source, str) and source in EXAMPLES:
        return problem_from_mapping(EXAMPLES[source], limits)
    return problem_from_mapping(read_problem_file(source), limits)


def read_problem_file(path: str | os.PathLike) -> Any:
    """The parsed YAML of a problem file (size-limited, UTF-8, safe_load), not yet validated."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_FILE_BYTES:
            raise ProblemError(f'{path}: the file is over {MAX_FILE_BYTES} bytes')
        text = path.read_text(encoding='utf-8')
    except OSError as exc:
        raise ProblemError(f'{path}: cannot read the problem file ({exc.strerror})') from None
    except UnicodeDecodeError:
        raise ProblemError(f'{path}: the problem file is not UTF-8 text') from None
    return parse_yaml(text, str(path))


def parse_yaml(text: str, where: str = 'problem') -> Any:
    """Parse YAML text safely: plain data only, YAML 1.2 floats, bounded alias expansion."""
    return load_user_yaml(text, where)
