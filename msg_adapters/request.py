"""PlanMotion requests and goals <-> the core's problem mapping (the problem-file format).

A request becomes a problem by :func:`job_from_request` (the node's one call): the mapping is
built here and validated by the core's :func:`aghf_planner.load_problem`, so the error messages
name the same fields as for a problem file. The other way, :func:`request_from_mapping` fills a
request from a problem file's mapping (the client's one call).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import yaml

from aghf_planner.errors import LimitExceededError, ProblemError, SystemDefinitionError
from aghf_planner.problem import Limits, Problem, load_problem, parse_yaml
from aghf_planner.settings import SolverSettings

from .obstacles import constraint_mapping, fill_constraints, recordable

# The solver settings a request carries; every other one is the core's default.
WIRE_SOLVER_KEYS = ('penalty', 'grid_points', 's_max', 'tolerance')
UINT32_MAX = 2**32 - 1

_CORE = SolverSettings()


@dataclass(frozen=True)
class RequestDefaults:
    """What a request's 0 (or empty frame_id) stands for: the node's parameters."""

    penalty: float = _CORE.penalty
    grid_points: int = _CORE.grid_points
    s_max: float = _CORE.s_max
    tolerance: float = _CORE.tolerance
    timeout: float = 60.0
    frame_id: str = 'map'


@dataclass(frozen=True)
class RequestLimits:
    """The node's limits on the fields a request carries beyond the core's :class:`Limits`.

    Checked before anything is parsed, so a request over them costs nothing.
    """

    max_definition_length: int = 100_000
    max_timeout: float = 86_400.0
    max_name_length: int = 256
    """``system`` (a built-in's name) and ``frame_id``: a ROS name or frame is far shorter."""
    max_array_length: int = 1024
    """``start``, ``goal``, the masks and ``initial_scale``: far above any state dimension."""


@dataclass(frozen=True)
class PlanJob:
    """A validated request: the problem, and how to plan and answer it."""

    problem: Problem
    mapping: dict[str, Any] = field(repr=False)
    timeout: float
    frame_id: str
    record: bool


def _or_default(value: float, default: float) -> float:
    return default if value == 0 else value


def problem_mapping(request: Any, defaults: RequestDefaults = RequestDefaults()) -> dict[str, Any]:
    """The problem mapping of a PlanMotion request or goal, node defaults filled in.

    A non-empty ``system_definition`` (YAML text of a system mapping) wins over ``system``;
    empty masks and an empty ``initial_scale`` are left to the core (all fixed, and (1, 1)).
    """
    if request.system_definition.strip():
        system = parse_yaml(request.system_definition, 'system_definition')
        if not isinstance(system, Mapping):
            raise SystemDefinitionError(
                'system_definition: expected a YAML mapping with states, controls, drift '
                'and inputs'
            )
    else:
        system = request.system
    return {
        'system': system,
        'start': list(request.start),
        'goal': list(request.goal),
        'start_free': list(request.start_free),
        'goal_free': list(request.goal_free),
        'free_terminal_time': bool(request.free_terminal_time),
        'terminal_time': float(request.terminal_time),
        'initial_scale': list(request.initial_scale),
        'solver': {
            'penalty': _or_default(float(request.penalty), defaults.penalty),
            'grid_points': int(_or_default(int(request.grid_points), defaults.grid_points)),
            's_max': _or_default(float(request.s_max), defaults.s_max),
            'tolerance': _or_default(float(request.tolerance), defaults.tolerance),
        },
        **constraint_mapping(request),
    }


def job_from_request(request: Any, defaults: RequestDefaults = RequestDefaults(),
                     limits: Limits = Limits(), wire: RequestLimits = RequestLimits()) -> PlanJob:
    """Validate a PlanMotion request or goal into a :class:`PlanJob`.

    The checks that cost nothing come first (the timeout, the definition's size, its number of
    states), then the core's validation. Raises the core's :class:`ProblemError` (or a
    subclass; :class:`LimitExceededError` for a limit) naming the offending field.
    """
    _check_fields_first(request, wire)
    timeout = float(request.timeout)
    if not math.isfinite(timeout) or timeout < 0:
        raise ProblemError(f'timeout: must be positive (or 0 for the node default), got {timeout}')
    if timeout > wire.max_timeout:
        raise LimitExceededError(
            f'timeout: {timeout:g} s is over the limit max_timeout = {wire.max_timeout:g} s')
    mapping = problem_mapping(request, defaults)
    _check_limits_first(mapping, limits)
    problem = load_problem(mapping, limits)
    return PlanJob(
        problem=problem,
        mapping=recordable(mapping),
        timeout=min(_or_default(timeout, defaults.timeout), wire.max_timeout),
        frame_id=request.frame_id or defaults.frame_id,
        record=bool(request.record),
    )


ARRAY_FIELDS = ('start', 'goal', 'start_free', 'goal_free', 'initial_scale', 'obstacles',
                'control_bounds')


def _check_fields_first(request: Any, wire: RequestLimits) -> None:
    """Every string and array field of a request against its bound, before any is read: the
    node answers a request over one at the cost of a few len() calls, whatever else it holds."""
    strings = (('system_definition', wire.max_definition_length, 'max_definition_length'),
               ('system', wire.max_name_length, 'max_name_length'),
               ('frame_id', wire.max_name_length, 'max_name_length'))
    for name, limit, label in strings:
        length = len(getattr(request, name))
        if length > limit:
            raise LimitExceededError(
                f'{name}: {length} characters is over the limit {label} = {limit}')
    for name in ARRAY_FIELDS:
        length = len(getattr(request, name))
        if length > wire.max_array_length:
            raise LimitExceededError(f'{name}: {length} values is over the limit '
                                     f'max_array_length = {wire.max_array_length}')


def _check_limits_first(mapping: Mapping[str, Any], limits: Limits) -> None:
    """The limits the core checks after parsing the system, checked before: a request over one
    is refused at no cost, whatever its other faults (the core's messages)."""
    system = mapping['system']
    states = system.get('states') if isinstance(system, Mapping) else None
    if isinstance(states, Sequence) and not isinstance(states, str):
        if len(states) > limits.max_dimension:
            raise LimitExceededError(
                f'system.states: {len(states)} states is over the limit {limits.max_dimension}')
    solver = mapping['solver']
    if solver['grid_points'] > limits.max_grid_points:
        raise LimitExceededError(f'solver.grid_points: {solver["grid_points"]} is over the limit '
                                 f'{limits.max_grid_points}')
    if solver['s_max'] > limits.max_s_max:  # (False for NaN: the core refuses it)
        raise LimitExceededError(f'solver.s_max: {solver["s_max"]:g} is over the limit '
                                 f'{limits.max_s_max:g}')


def request_from_mapping(mapping: Mapping[str, Any], request_type: type, *,
                         timeout: float = 0.0, frame_id: str = '', record: bool = False) -> Any:
    """A PlanMotion request (or goal) of ``request_type`` for a problem-file mapping.

    The mapping is validated by the core first (with no grid-point limit: that is the node's to
    set). Solver settings the request cannot carry, and initial_curve, raise
    :class:`ProblemError` rather than being dropped; absent solver settings go as 0 (node
    default).
    """
    problem = load_problem(mapping, Limits(max_grid_points=UINT32_MAX))
    solver = mapping.get('solver') or {}
    if mapping.get('initial_curve') is not None:
        raise ProblemError('initial_curve: a PlanMotion request cannot carry an initial curve')
    for key in sorted(set(solver) - set(WIRE_SOLVER_KEYS)):
        if solver[key] != getattr(_CORE, key):
            raise ProblemError(
                f'solver.{key}: a PlanMotion request carries only '
                f'{", ".join(WIRE_SOLVER_KEYS)}; remove it or plan locally with aghf-plan'
            )
    system = mapping['system']
    settings = problem.solver
    request = request_type(
        system=system if isinstance(system, str) else problem.system.name,
        system_definition='' if isinstance(system, str) else yaml.safe_dump(
            _plain(system), sort_keys=False),
        start=list(problem.start),
        goal=list(problem.goal),
        start_free=list(problem.start_free) if 'start_free' in mapping else [],
        goal_free=list(problem.goal_free) if 'goal_free' in mapping else [],
        free_terminal_time=problem.free_terminal_time,
        terminal_time=problem.terminal_time,
        initial_scale=list(problem.initial_scale) if 'initial_scale' in mapping else [],
        penalty=settings.penalty if 'penalty' in solver else 0.0,
        grid_points=settings.grid_points if 'grid_points' in solver else 0,
        s_max=settings.s_max if 's_max' in solver else 0.0,
        tolerance=settings.tolerance if 'tolerance' in solver else 0.0,
        timeout=float(timeout),
        frame_id=frame_id,
        record=record,
    )
    fill_constraints(request, problem)
    return request


def _plain(value: Any) -> Any:
    """Mappings and sequences as plain dicts and lists, for yaml.safe_dump."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value
