"""PlanMotion's obstacles, occupancy map and control bounds <-> the problem mapping (issue 13).

The request's ``obstacles`` (Obstacle messages), ``map`` (a nav_msgs/OccupancyGrid with
``map_threshold`` and ``map_inflation``) and ``control_bounds`` (flat [lo, hi] pairs, or one
u_max) become the problem file's ``obstacles:`` and ``control_bounds:``, validated by the core;
the answer's clearance, distance and bounds come from the plan's stats.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from nav_msgs.msg import OccupancyGrid

from aghf_interfaces.msg import Obstacle
from aghf_planner.errors import LimitExceededError, ProblemError
from aghf_planner.obstacles import MAX_DISCS, MAX_GRID_CELLS
from aghf_planner.result import PlanResult

DEFAULT_THRESHOLD = 50.0


def grid_mapping(grid: OccupancyGrid, threshold: float, inflation: float) -> dict[str, Any]:
    """An OccupancyGrid as the problem file's grid obstacle (cells as a numpy array)."""
    info = grid.info
    cells = int(info.width) * int(info.height)
    if cells > MAX_GRID_CELLS:
        raise LimitExceededError(f'map: {info.width} x {info.height} cells is over the limit '
                                 f'{MAX_GRID_CELLS}')
    if len(grid.data) != cells:
        raise ProblemError(f'map.data: {len(grid.data)} cells for info.width x info.height = '
                           f'{cells}')
    q = info.origin.orientation
    if abs(q.x) > 1e-9 or abs(q.y) > 1e-9 or abs(q.z) > 1e-9:
        raise ProblemError('map.info.origin.orientation: a rotated map is not supported')
    return {
        'grid': np.asarray(grid.data, dtype=np.int8).reshape(info.height, info.width),
        'resolution': float(info.resolution),
        'origin': [float(info.origin.position.x), float(info.origin.position.y)],
        'threshold': float(threshold) or DEFAULT_THRESHOLD,
        'inflation': float(inflation),
    }


def constraint_mapping(request: Any) -> dict[str, Any]:
    """The ``obstacles`` and ``control_bounds`` entries of a request's problem mapping."""
    if len(request.obstacles) > MAX_DISCS:
        raise LimitExceededError(f'obstacles: {len(request.obstacles)} obstacles is over the '
                                 f'limit {MAX_DISCS}')
    obstacles: list[dict[str, Any]] = [
        {'center': [o.center.x, o.center.y] + ([o.center.z] if o.sphere else []),
         'radius': float(o.radius), 'margin': float(o.margin)}
        for o in request.obstacles
    ]
    if request.map.info.width or request.map.info.height:
        obstacles.append(grid_mapping(request.map, request.map_threshold, request.map_inflation))
    out: dict[str, Any] = {}
    if obstacles:
        out['obstacles'] = obstacles
    bounds = [float(b) for b in request.control_bounds]
    if len(bounds) == 1:
        out['control_bounds'] = bounds[0]
    elif bounds:
        if len(bounds) % 2:
            raise ProblemError(f'control_bounds: expected one u_max or [lo, hi] pairs, got '
                               f'{len(bounds)} values')
        out['control_bounds'] = [bounds[i:i + 2] for i in range(0, len(bounds), 2)]
    return out


def recordable(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """The mapping with a grid's cells replaced by their shape (for the YAML of a recording)."""
    obstacles = mapping.get('obstacles')
    if not obstacles:
        return dict(mapping)
    shown = [{**{k: v for k, v in o.items() if k != 'grid'},
              'grid_shape': list(np.shape(o['grid']))} if 'grid' in o else o for o in obstacles]
    return {**mapping, 'obstacles': shown}


def fill_constraints(request: Any, problem: Any) -> None:
    """Fill a request's obstacles, map and control_bounds from a validated core problem."""
    obstacles = problem.obstacles
    if obstacles is not None:
        request.obstacles = [
            Obstacle(center=Point(x=d.center[0], y=d.center[1],
                                  z=d.center[2] if len(d.center) == 3 else 0.0),
                     radius=d.radius, margin=d.margin, sphere=len(d.center) == 3)
            for d in obstacles.discs
        ]
        for m in obstacles.maps:
            grid = OccupancyGrid()
            grid.info.width, grid.info.height = int(m.grid.shape[1]), int(m.grid.shape[0])
            grid.info.resolution = float(m.resolution)
            grid.info.origin.position.x, grid.info.origin.position.y = m.origin
            grid.info.origin.orientation.w = 1.0
            grid.data = np.clip(np.rint(m.grid), -1, 100).astype(np.int8).ravel().tolist()
            request.map = grid
            request.map_threshold = float(m.threshold)
            request.map_inflation = float(m.inflation)
    if problem.control_bounds is not None:
        request.control_bounds = [float(v) for v in np.asarray(problem.control_bounds).ravel()]


def fill_clearance(answer: Any, result: PlanResult | None = None) -> None:
    """The answer's clearance, min_distance and bounds_hold from a plan's stats.

    Without obstacles (or bounds) a plan's are inf (true); NaN (false) when there is no plan.
    """
    stats: Mapping[str, Any] = {} if result is None else result.stats
    planned = result is not None and result.controls.size > 0
    for key in ('clearance', 'min_distance'):
        value = stats.get(key, math.inf if planned else None)
        setattr(answer, key, math.nan if value is None else float(value))
    answer.bounds_hold = planned and bool(stats.get('bounds_hold', True))
