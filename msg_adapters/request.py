"""PlanMotion requests and goals <-> the core's problem mapping (the problem-file format).

A request becomes a problem by :func:`job_from_request` (the node's one call): the mapping is
built here and validated by the core's :func:`aghf_planner.load_problem`, so the error messages
name the same fields as for a problem file. The other way, :func:`request_from_mapping` fills a
request from a problem file's mapping (the client's one call).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import yaml

from aghf_planner.errors import ProblemError, SystemDefinitionError
from aghf_planner.limits import Limits, check_sizes, checked_timeout
from aghf_planner.problem import Problem, load_problem, parse_yaml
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


SIZED_FIELDS = ('system_definition', 'system', 'frame_id', 'start', 'goal', 'start_free',
                'goal_free', 'initial_scale', 'obstacles', 'control_bounds')
"""The request's text and array fields, checked by length (the core's ``check_sizes``) before
any is read."""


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
                     limits: Limits = Limits()) -> PlanJob:
    """Validate a PlanMotion request or goal into a :class:`PlanJob`.

    The core checks every limit once, the cheap ones first (the fields' lengths, the timeout,
    then, before any expression is parsed, the number of states and the solver values). Raises
    the core's :class:`ProblemError` (or a subclass; :class:`LimitExceededError` for a limit)
    naming the offending field.
    """
    check_sizes({name: getattr(request, name) for name in SIZED_FIELDS}, limits)
    timeout = checked_timeout(request.timeout, limits)
    mapping = problem_mapping(request, defaults)
    problem = load_problem(mapping, limits)
    return PlanJob(
        problem=problem,
        mapping=recordable(mapping),
        timeout=min(_or_default(timeout, defaults.timeout), limits.max_timeout),
        frame_id=request.frame_id or defaults.frame_id,
        record=bool(request.record),
    )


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
