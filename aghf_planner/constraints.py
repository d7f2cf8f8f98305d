"""Plans that keep clear (issue 13): obstacle and control-bound penalties raised in stages.

:class:`KeepClear` is the planner's one hook: it routes the initial curve around the obstacles
when the straight line crosses one, gives the penalties for every discretisation
(:meth:`KeepClear.terms`), and tells the planner's constraint stages which weight to raise
(:meth:`KeepClear.raises`): the obstacle weight while the curve comes closer than a margin, the
dynamics penalty while the curve keeps clear but the integrated path does not, the bound weight
while the extracted control leaves its bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ProblemError
from .extraction import Extraction, dense_path, midpoint_controls
from .flow import Discretization
from .model import FlowModel
from .obstacles import (
    Clearance,
    ControlPenalty,
    ObstaclePenalty,
    bound_violation,
    pose_indices,
    resample,
    route,
)
from .problem import Problem
from .result import finite_or_none

OBSTACLE_WEIGHT = 1e2
"""The obstacle penalty's first weight, per unit time and squared length of intrusion."""
BOUND_WEIGHT = 1e1
"""The control-bound penalty's first weight, per unit time and squared excess of control."""
STAGE_FACTOR = 10.0
"""A raise multiplies a weight by this (the planner's constraint stages, planner.py)."""
MAX_WEIGHT = 1e8
"""No weight (nor the dynamics penalty) is raised beyond this."""


@dataclass(frozen=True, eq=False)
class KeepClear:
    """The obstacles' clearance field and the control bounds of one problem, for one model."""

    model: FlowModel
    field: Clearance | None
    bounds: np.ndarray | None
    required: float = 0.0
    """The least clearance the path must keep: 0, or a start's or goal's own when it lies
    within a margin (the plan may come as close as they are, nowhere closer)."""

    @classmethod
    def of(cls, problem: Problem, model: FlowModel) -> KeepClear | None:
        """The hook for ``problem``, or None without obstacles and bounds.

        Refuses (ProblemError) a start or goal whose fixed pose lies inside an obstacle.
        """
        if problem.obstacles is None and problem.control_bounds is None:
            return None
        field, required = None, 0.0
        if problem.obstacles is not None:
            system = problem.system
            index = pose_indices(system.states, system.pose_map(), problem.obstacles.dimension)
            field = Clearance(problem.obstacles, index)
            for key, state, free in (('start', problem.start, problem.start_free),
                                     ('goal', problem.goal, problem.goal_free)):
                if any(free[i] for i in index):
                    continue
                c = field.of_states(np.array([state]))[0]
                distance = c + field.all_margins
                if distance.min() < 0:
                    k = int(np.argmin(distance))
                    raise ProblemError(
                        f'{key}: inside {field.label(k)} (signed distance '
                        f'{distance[k]:.3g} < 0): no plan can keep clear of it')
                required = min(required, float(c.min()))
        return cls(model, field, problem.control_bounds, required)

    def keeps_clear(self, clearance: float | None) -> bool:
        """Whether a path's (or curve's) smallest clearance is enough."""
        return clearance is None or clearance >= self.required

    # -- the initial curve --------------------------------------------------------------------

    def initial_curve(self, problem: Problem, X0: np.ndarray, grid: np.ndarray
                      ) -> np.ndarray | None:
        """``X0``, or its pose part routed around the obstacles when it crosses one.

        Only the straight line is rerouted (a user's curve is kept); None when no route exists.
        """
        field = self.field
        if field is None or problem.initial_curve is not None:
            return X0
        if self.keeps_clear(float(np.min(field.along(X0), initial=np.inf))):  # between nodes too
            return X0
        pose = field.pose(X0)
        polyline = route(field, pose[0], pose[-1], self.required)
        if polyline is None:
            return None
        X = X0.copy()
        X[:, field.pose_index] = resample(polyline, (grid - grid[0]) / (grid[-1] - grid[0]))
        return X

    def walled_off(self) -> str:
        """The message of a problem whose goal no route reaches clear of the obstacles."""
        return ('no route clear of the obstacles joins the start to the goal in the pose '
                'coordinates (searched on a grid): the goal is walled off')

    def hit_message(self, stats: dict[str, Any]) -> str:
        """The message of a plan whose integrated path comes within a margin."""
        stages = stats.get('constraint_stages', [])
        weight = stages[-1]['obstacle_weight'] if stages else OBSTACLE_WEIGHT
        return (f'the integrated path comes within the margin of an obstacle (clearance '
                f'{stats["clearance"]:.3g} < {self.required:.3g}, signed distance '
                f'{stats["min_distance"]:.3g}) '
                f'after {len(stages)} stage(s) up to obstacle weight {weight:g}: the goal may '
                'not be reachable clear of the obstacles in this time; try a longer '
                'terminal_time, an initial_curve around them or more grid_points')

    # -- the stages -----------------------------------------------------------------------------

    def terms(self, obstacle_weight: float, bound_weight: float) -> tuple:
        """The penalties at these weights, for ``Discretization(..., terms=...)``."""
        model, out = self.model, []
        if self.field is not None:
            out.append(ObstaclePenalty(self.field, obstacle_weight, model.n))
        if self.bounds is not None:
            out.append(ControlPenalty(self.bounds, bound_weight, model.control_slice,
                                      model.n, model.scale_index))
        return tuple(out)

    def raises(self, disc: Discretization, X: np.ndarray, ex: Extraction) -> tuple[bool, ...]:
        """Which weights to raise: (dynamics penalty, obstacle, bound); none when all hold.

        The obstacle weight while the flowed curve comes within a margin; the dynamics penalty
        while the curve keeps clear but the integrated path (which slips off it by the
        dynamics defect) does not; the bound weight while the midpoint controls leave their
        bounds.
        """
        m = self.measure(disc, X, ex)
        path_clear = self.keeps_clear(m.get('clearance'))
        curve_clear = self.field is None or self.keeps_clear(self.field.minimum(X))
        within = m.get('control_bound_violation', 0.0) <= 0
        return (curve_clear and not path_clear, not curve_clear, not within)

    def measure(self, disc: Discretization, X: np.ndarray, ex: Extraction) -> dict[str, Any]:
        """What the answer tells: clearance and distance along the integrated path, bounds."""
        out: dict[str, Any] = {}
        if self.field is not None:
            along = self.field.along(dense_path(disc.model, ex))
            out['clearance'] = finite_or_none(float(np.min(along, initial=np.inf)))
            out['min_distance'] = finite_or_none(float(np.min(along + self.field.all_margins,
                                                              initial=np.inf)))
        if self.bounds is not None:
            out['control_bound_violation'] = bound_violation(self.bounds,
                                                             midpoint_controls(disc, X))
            out['bounds_hold'] = bound_violation(self.bounds, ex.controls) <= 0
        return out
