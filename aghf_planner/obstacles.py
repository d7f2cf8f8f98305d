"""Obstacles and control bounds as smooth penalties in the Lagrangian (issue 13).

Obstacles live in the pose coordinates of the system (:meth:`System.pose_map`: x, y[, z]):
discs/spheres with a radius and a clearance margin, and occupancy grids (the content of a
nav_msgs/OccupancyGrid as numpy) turned into a signed distance field by
``scipy.ndimage.distance_transform_edt`` and a cubic B-spline, so that the penalty has a
continuous gradient and Hessian for the flow's Jacobian and the Newton polish.

The *clearance* of a point to an obstacle is its signed distance to the obstacle's surface minus
the margin: the plan keeps clear where it is >= 0. The penalty acts on a target a little inside
the free space (``margin + buffer``), so that a penalty solution, which always violates its
target a little, still keeps the margin itself; the planner raises the weight in stages until
the integrated path does. Control bounds are penalised the same way on the extracted control
(and the returned controls are clipped to them, so they hold exactly in the answer).

Every penalty here is a :class:`LagrangianTerm`: a cost per interval midpoint, given the
midpoint state, the residual ``w`` and its derivatives, that the discrete action adds as
``sum_k dt_k term(xbar_k, w_k)`` (see :class:`aghf_planner.flow.Discretization`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .errors import LimitExceededError, ProblemError, shown_list

MAX_DISCS = 256
MAX_GRID_CELLS = 4_000_000
MAX_MAGNITUDE = 1e6
"""No coordinate, radius, margin, resolution or bound may be larger in size."""
DISC_BUFFER = 0.02
"""The penalty's target lies this fraction of (radius + margin) beyond a disc's margin."""
GRID_BUFFER = 0.5
"""... and this many cells beyond a grid's inflation (the signed distance field is only as
accurate as about half a cell)."""
BOUND_BUFFER = 0.002
"""The control penalty's target lies this fraction of the bound's width inside the bound."""
_CENTRE_EPS = 1e-9  # |p - c| regularised as sqrt(|p - c|^2 + eps^2): smooth at the centre


# ---------------------------------------------------------------------------------------------
# The problem's obstacles and bounds (validated data)


@dataclass(frozen=True)
class Disc:
    """A disc (2 coordinates) or sphere (3) in the pose coordinates, with a clearance margin."""

    center: tuple[float, ...]
    radius: float
    margin: float = 0.0


@dataclass(frozen=True)
class OccupancyMap:
    """An occupancy grid (rows along y, columns along x, as nav_msgs/OccupancyGrid's data).

    A cell is occupied when its value is >= ``threshold`` or unknown (negative); outside the
    grid counts as occupied (as for a Nav2 planner, the map must cover the motion).
    ``inflation`` is the clearance margin; ``origin`` is the outer corner of cell (0, 0).
    """

    grid: np.ndarray = field(compare=False)
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)
    threshold: float = 50.0
    inflation: float = 0.0

    @property
    def occupied(self) -> np.ndarray:
        """Which cells are obstacles, (rows, cols) bool."""
        return (self.grid >= self.threshold) | (self.grid < 0)


@dataclass(frozen=True)
class Obstacles:
    """Everything the plan must keep clear of."""

    discs: tuple[Disc, ...] = ()
    maps: tuple[OccupancyMap, ...] = ()

    @property
    def dimension(self) -> int:
        """How many pose coordinates the obstacles use (2 or 3)."""
        return max([len(d.center) for d in self.discs] + [2] * bool(self.maps), default=2)

    def describe(self, cells: bool = False) -> list[dict[str, Any]]:
        """Plain, JSON-able description (plan.json, recordings); a grid by its size only, or
        with its cells (an array) when asked (for plots)."""
        out: list[dict[str, Any]] = [
            {'center': list(d.center), 'radius': d.radius, 'margin': d.margin}
            for d in self.discs
        ]
        out += [{**({'grid': m.grid} if cells else {}),
                 'grid_shape': list(m.grid.shape), 'resolution': m.resolution,
                 'origin': list(m.origin), 'threshold': m.threshold,
                 'inflation': m.inflation} for m in self.maps]
        return out


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ProblemError(f'{where}: expected a number, got {type(value).__name__}')
    out = float(value)
    if not math.isfinite(out):
        raise ProblemError(f'{where}: expected a finite number, got {value!r}')
    if abs(out) > MAX_MAGNITUDE:
        raise LimitExceededError(f'{where}: {out:g} is over the limit {MAX_MAGNITUDE:g} in size')
    return out


def _nonnegative(value: Any, where: str) -> float:
    out = _number(value, where)
    if out < 0:
        raise ProblemError(f'{where}: must not be negative, got {out:g}')
    return out


def _sequence(value: Any) -> bool:
    return isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, (str, bytes))


def _disc(value: Mapping[str, Any], where: str) -> Disc:
    unknown = set(map(str, value)) - {'center', 'radius', 'margin'}
    if unknown:
        raise ProblemError(f'{where}: unknown key(s) {shown_list(unknown)}; allowed: center, '
                           'radius, margin (or grid, resolution, origin, threshold, inflation)')
    for key in ('center', 'radius'):
        if key not in value:
            raise ProblemError(f'{where}: missing key {key!r}')
    center = value['center']
    if not _sequence(center) or len(center) not in (2, 3):
        raise ProblemError(f'{where}.center: expected [x, y] or [x, y, z]')
    radius = _number(value['radius'], f'{where}.radius')
    if radius <= 0:
        raise ProblemError(f'{where}.radius: must be positive, got {radius:g}')
    return Disc(tuple(_number(c, f'{where}.center[{i}]') for i, c in enumerate(center)),
                radius, _nonnegative(value.get('margin', 0.0), f'{where}.margin'))


def _grid(value: Mapping[str, Any], where: str) -> OccupancyMap:
    allowed = {'grid', 'resolution', 'origin', 'threshold', 'inflation'}
    unknown = set(map(str, value)) - allowed
    if unknown:
        raise ProblemError(f'{where}: unknown key(s) {shown_list(unknown)}; '
                           f'allowed: {", ".join(sorted(allowed))}')
    if 'resolution' not in value:
        raise ProblemError(f"{where}: missing key 'resolution'")
    rows = value['grid']
    if isinstance(rows, np.ndarray):
        grid = rows
    else:
        if not _sequence(rows) or not rows or not all(_sequence(r) for r in rows):
            raise ProblemError(f'{where}.grid: expected a list of rows of cell values')
        if len(rows) * max(len(r) for r in rows) > MAX_GRID_CELLS:
            raise LimitExceededError(f'{where}.grid: over the limit of {MAX_GRID_CELLS} cells')
        if len({len(r) for r in rows}) != 1:
            raise ProblemError(f'{where}.grid: every row must have the same length')
        try:
            grid = np.array(rows, dtype=float)
        except (TypeError, ValueError):
            raise ProblemError(f'{where}.grid: expected numbers (occupancy 0-100, -1 unknown)'
                               ) from None
    if grid.ndim != 2 or min(grid.shape) < 2:
        raise ProblemError(f'{where}.grid: expected a 2-D grid of at least 2 x 2 cells')
    if grid.size > MAX_GRID_CELLS:
        raise LimitExceededError(f'{where}.grid: {grid.size} cells is over the limit '
                                 f'{MAX_GRID_CELLS}')
    grid = np.asarray(grid, dtype=float)
    if not np.all(np.isfinite(grid)):
        raise ProblemError(f'{where}.grid: expected finite numbers')
    resolution = _number(value['resolution'], f'{where}.resolution')
    if not resolution >= 1e-6:
        raise ProblemError(f'{where}.resolution: must be at least 1e-6, got {resolution:g}')
    origin = value.get('origin', (0.0, 0.0))
    if not _sequence(origin) or len(origin) != 2:
        raise ProblemError(f'{where}.origin: expected [x, y]')
    return OccupancyMap(grid, resolution,
                        tuple(_number(c, f'{where}.origin[{i}]') for i, c in enumerate(origin)),
                        _number(value.get('threshold', 50.0), f'{where}.threshold'),
                        _nonnegative(value.get('inflation', 0.0), f'{where}.inflation'))


def obstacles_from_spec(value: Any, pose_names: Sequence[str]) -> Obstacles | None:
    """Validate the problem's ``obstacles:`` (a list of discs and grids) into :class:`Obstacles`.

    ``pose_names`` are the pose keys the system has (of x, y, z): the obstacles need x and y,
    spheres z too.
    """
    if value is None or (_sequence(value) and len(value) == 0):
        return None
    if not _sequence(value):
        raise ProblemError('obstacles: expected a list of {center, radius, margin} or '
                           '{grid, resolution, origin, threshold, inflation}')
    if len(value) > MAX_DISCS:
        raise LimitExceededError(f'obstacles: {len(value)} obstacles is over the limit '
                                 f'{MAX_DISCS}')
    discs, maps = [], []
    for i, item in enumerate(value):
        where = f'obstacles[{i}]'
        if not isinstance(item, Mapping):
            raise ProblemError(f'{where}: expected a mapping {{center, radius, margin}} or '
                               '{grid, resolution, ...}')
        if 'grid' in item:
            maps.append(_grid(item, where))
        else:
            discs.append(_disc(item, where))
    if len(maps) > 1:
        raise ProblemError('obstacles: at most one occupancy grid')
    out = Obstacles(tuple(discs), tuple(maps))
    needed = ('x', 'y', 'z')[: out.dimension]
    missing = [k for k in needed if k not in pose_names]
    if missing:
        raise ProblemError(
            f'obstacles: the system has no pose {", ".join(missing)} (name states x, y[, z] '
            'or give system.pose)')
    return out


def bounds_from_spec(value: Any, m: int) -> np.ndarray | None:
    """Validate ``control_bounds:`` (u_max for all, or [lo, hi] per control) into (m, 2)."""
    if value is None or (_sequence(value) and len(value) == 0):
        return None
    if not _sequence(value):
        u = _number(value, 'control_bounds')
        if u <= 0:
            raise ProblemError(f'control_bounds: u_max must be positive, got {u:g}')
        return np.tile([-u, u], (m, 1))
    if len(value) != m:
        raise ProblemError(f'control_bounds: expected {m} entries, one per control, '
                           f'got {len(value)}')
    out = np.empty((m, 2))
    for i, item in enumerate(value):
        where = f'control_bounds[{i}]'
        if _sequence(item):
            if len(item) != 2:
                raise ProblemError(f'{where}: expected [lo, hi] or a number u_max')
            out[i] = [_number(item[0], f'{where}[0]'), _number(item[1], f'{where}[1]')]
        else:
            u = _number(item, where)
            out[i] = [-u, u]
        if not out[i, 0] < out[i, 1]:
            raise ProblemError(f'{where}: expected lo < hi, got [{out[i, 0]:g}, {out[i, 1]:g}]')
    return out


# ---------------------------------------------------------------------------------------------
# Signed distance


class _GridField:
    """The signed distance to the occupied cells of a map, an interpolating cubic B-spline.

    Cell centres carry ``edt(free) - edt(occupied)`` shifted by half a cell (the surface lies
    between the centres); the grid is padded by a ring of occupied cells, and beyond the padded
    extent the distance goes on falling with the distance to it. The spline's coefficients come
    from ``scipy.ndimage.spline_filter`` once; a point's value, gradient and Hessian from its
    4 x 4 neighbourhood (C2, a few microseconds a point whatever the map's size).
    """

    PAD = 3

    def __init__(self, grid_map: OccupancyMap):
        from scipy.ndimage import distance_transform_edt, spline_filter

        occ = np.pad(grid_map.occupied, self.PAD, constant_values=True)
        res = grid_map.resolution
        outside = distance_transform_edt(~occ) * res
        inside = distance_transform_edt(occ) * res
        sdf = np.where(occ, -(inside - 0.5 * res), outside - 0.5 * res)
        self.coefficients = spline_filter(sdf, order=3, mode='mirror')
        self.res = res
        # centre of padded cell (0, 0), and the box where the 4 x 4 neighbourhood stays inside
        self.first = np.array(grid_map.origin) + (0.5 - self.PAD) * res
        self.shape = np.array(occ.shape[::-1])  # (columns: x, rows: y)
        self.lo = self.first + res
        self.hi = self.first + (self.shape - 3) * res
        self.margin = grid_map.inflation
        self.buffer = GRID_BUFFER * res

    @staticmethod
    def _basis(t: np.ndarray, order: int) -> list[np.ndarray]:
        """Cubic B-spline weights of the four neighbours (and their derivatives in t)."""
        u = 1 - t
        out = [np.stack([u**3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1,
                         t**3], axis=-1) / 6]
        if order >= 1:
            out.append(np.stack([-u**2, 3 * t**2 - 4 * t, -3 * t**2 + 2 * t + 1, t**2],
                                axis=-1) / 2)
        if order >= 2:
            out.append(np.stack([u, 3 * t - 2, 1 - 3 * t, t], axis=-1))
        return out

    def derivatives(self, p: np.ndarray, order: int):
        """Signed distance (N,), gradient (N, 2) and Hessian (N, 2, 2) (None below ``order``)."""
        q = np.clip(p, self.lo, self.hi)
        off = p - q
        beyond = np.sqrt(np.sum(off**2, axis=1))
        index = (q - self.first) / self.res
        cell = np.minimum(np.floor(index).astype(int), self.shape - 3)
        t = index - cell
        bx, by = self._basis(t[:, 0], order), self._basis(t[:, 1], order)
        k = np.arange(-1, 3)
        rows, cols = cell[:, 1, None] + k, cell[:, 0, None] + k
        C = self.coefficients[rows[:, :, None], cols[:, None, :]]

        def ev(wy, wx):
            return np.einsum('na,nb,nab->n', wy, wx, C)

        d = ev(by[0], bx[0]) - beyond
        if order < 1:
            return d, None, None
        # q = clip(p): the spline's derivatives along the clamped axes vanish, and the distance
        # beyond the box, |p - q|, adds its own
        inside = (off == 0).astype(float)
        unit = np.divide(off, beyond[:, None], out=np.zeros_like(off), where=beyond[:, None] > 0)
        g = np.stack([ev(by[0], bx[1]), ev(by[1], bx[0])], axis=1) / self.res * inside - unit
        if order < 2:
            return d, g, None
        H = np.empty((len(p), 2, 2))
        H[:, 0, 0] = ev(by[0], bx[2])
        H[:, 1, 1] = ev(by[2], bx[0])
        H[:, 0, 1] = H[:, 1, 0] = ev(by[1], bx[1])
        H *= inside[:, :, None] * inside[:, None, :] / self.res**2
        clamped = 1.0 - inside
        curvature = (clamped[:, :, None] * np.eye(2) - unit[:, :, None] * unit[:, None, :])
        H -= np.divide(curvature, beyond[:, None, None], out=np.zeros_like(curvature),
                       where=beyond[:, None, None] > 0)
        return d, g, H


_FIELDS: dict[tuple, _GridField] = {}
FIELD_CACHE = 2
"""Distance fields kept for the next plans (a node's map_topic map serves many requests)."""


def _grid_field(grid_map: OccupancyMap) -> _GridField:
    """The map's distance field, from the cache when the same map was seen lately."""
    import hashlib

    occupied = grid_map.occupied
    key = (hashlib.blake2b(np.packbits(occupied).tobytes()).hexdigest(), occupied.shape,
           grid_map.resolution, grid_map.origin, grid_map.inflation)
    field = _FIELDS.pop(key, None) or _GridField(grid_map)
    _FIELDS[key] = field
    while len(_FIELDS) > FIELD_CACHE:
        _FIELDS.pop(next(iter(_FIELDS)))
    return field


class Clearance:
    """Clearance (signed distance minus margin) of states to every obstacle, with derivatives.

    ``pose_index`` picks the pose coordinates (x, y[, z]) out of a state; the derivatives are
    in those coordinates.
    """

    def __init__(self, obstacles: Obstacles, pose_index: Sequence[int]):
        self.obstacles = obstacles
        self.pose_index = np.asarray(pose_index, dtype=int)
        discs = obstacles.discs
        dim = len(self.pose_index)
        self.centers = np.array([list(d.center) + [0.0] * (dim - len(d.center)) for d in discs]
                                ).reshape(len(discs), dim)
        # A disc (2 coordinates) in a 3-D pose is a vertical cylinder: z is not compared.
        self.mask = np.array([[1.0] * len(d.center) + [0.0] * (dim - len(d.center))
                              for d in discs]).reshape(len(discs), dim)
        self.radii = np.array([d.radius for d in discs])
        self.margins = np.array([d.margin for d in discs])
        self.fields = tuple(_grid_field(m) for m in obstacles.maps)
        self.buffers = np.concatenate([DISC_BUFFER * (self.radii + self.margins),
                                       [f.buffer for f in self.fields]])
        self.count = len(discs) + len(self.fields)

    def label(self, k: int) -> str:
        """How messages name the k-th obstacle (the discs first, then the grid)."""
        n = len(self.radii)
        return f'disc {k} (center {self.centers[k].tolist()})' if k < n else 'the occupancy grid'

    def pose(self, states: np.ndarray) -> np.ndarray:
        """The pose coordinates of states (N, n) -> (N, dim)."""
        return np.asarray(states)[:, self.pose_index]

    def derivatives(self, p: np.ndarray, order: int = 0):
        """Clearances (N, K), and their gradient (N, K, dim) and Hessian (N, K, dim, dim)."""
        N, dim = p.shape
        diff = (p[:, None, :] - self.centers[None]) * self.mask[None]
        r = np.sqrt(np.sum(diff**2, axis=2) + _CENTRE_EPS**2)
        values = [r - self.radii - self.margins]
        grads, hessians = [], []
        if order >= 1:
            unit = diff / r[..., None]
            grads.append(unit)
            if order >= 2:
                eye = np.eye(dim) * self.mask[None, :, :, None]
                outer = unit[..., :, None] * unit[..., None, :]
                hessians.append((eye - outer) / r[..., None, None])
        for f in self.fields:
            d, g, H = f.derivatives(p[:, :2], order)
            values.append((d - f.margin)[:, None])
            if order >= 1:
                grads.append(np.pad(g, ((0, 0), (0, dim - 2)))[:, None])
            if order >= 2:
                hessians.append(np.pad(H, ((0, 0), (0, dim - 2), (0, dim - 2)))[:, None])
        value = np.concatenate(values, axis=1)
        grad = np.concatenate(grads, axis=1) if order >= 1 else None
        hess = np.concatenate(hessians, axis=1) if order >= 2 else None
        return value, grad, hess

    def of_states(self, states: np.ndarray) -> np.ndarray:
        """Clearances of states (N, n) to every obstacle, (N, K)."""
        return self.derivatives(self.pose(states))[0]

    def minimum(self, states: np.ndarray) -> float:
        """The smallest clearance along states (N, n): >= 0 keeps every margin."""
        if len(states) == 0 or self.count == 0:
            return math.inf
        return float(np.min(self.of_states(states)))

    def along(self, states: np.ndarray) -> np.ndarray:
        """Each obstacle's least clearance (K,) along the polyline through states (N, n): a
        disc's at the closest point of every segment, not only at the vertices (a path between
        two samples can cross a small disc); the grid's at the vertices."""
        p = self.pose(states)
        values = [self.derivatives(p)[0].min(axis=0)] if len(p) else []
        if len(p) > 1 and len(self.radii):
            a, ab = p[:-1, None, :], (p[1:] - p[:-1])[:, None, :] * self.mask[None]
            ac = (self.centers[None] - a) * self.mask[None]
            length2 = np.sum(ab**2, axis=2)
            t = np.clip(np.sum(ac * ab, axis=2) / np.where(length2 > 0, length2, 1.0), 0, 1)
            gap = np.sqrt(np.sum((ac - t[..., None] * ab) ** 2, axis=2))
            values.append(np.concatenate([(gap - self.radii - self.margins).min(axis=0),
                                          np.full(len(self.fields), np.inf)]))
        return np.min(values, axis=0) if values else np.full(self.count, np.inf)

    @property
    def all_margins(self) -> np.ndarray:
        """The margin of every obstacle, (K,): the discs', then the grid's inflation."""
        return np.concatenate([self.margins, [f.margin for f in self.fields]])

    def distance(self, states: np.ndarray) -> float:
        """The smallest signed distance to an obstacle's surface along states (no margin)."""
        if len(states) == 0 or self.count == 0:
            return math.inf
        return float(np.min(self.of_states(states) + self.all_margins))


def pose_indices(states: Sequence[str], pose_map: Mapping[str, str], dim: int) -> tuple[int, ...]:
    """Indices of the pose coordinates x, y[, z] among the states."""
    return tuple(states.index(pose_map[k]) for k in ('x', 'y', 'z')[:dim])


def clearance(obstacles: Obstacles, pose_index: Sequence[int], states: np.ndarray) -> float:
    """Minimum clearance (signed distance minus margin) along states: the stage loop's test."""
    return Clearance(obstacles, pose_index).minimum(states)


def bound_violation(bounds: np.ndarray | None, controls: np.ndarray) -> float:
    """How far controls (K, m) go beyond their bounds (m, 2): 0 when they hold."""
    if bounds is None or controls.size == 0:
        return 0.0
    over = np.maximum(controls - bounds[:, 1], bounds[:, 0] - controls)
    return float(max(np.max(over), 0.0))


# ---------------------------------------------------------------------------------------------
# Penalties: terms of the Lagrangian


class LagrangianTerm(Protocol):
    """A cost per interval midpoint, added to the discrete action as ``sum_k dt_k term``."""

    def value(self, xb: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The cost at K midpoints (states xb (K, n), residuals w (K, n)), shape (K,)."""

    def derivatives(self, xb: np.ndarray, w: np.ndarray, J: np.ndarray, S: np.ndarray | None,
                    order: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Gradient (K, 2n) and, for ``order`` 2, Hessian (K, 2n, 2n) in z = (x, v)."""


def hinge(z: np.ndarray, eps: np.ndarray):
    """A C2 quadratic hinge: 0 for z <= 0, z^3/(3 eps) up to eps, then z^2 - eps z + eps^2/3.

    Returns value, first and second derivative.
    """
    zp = np.maximum(z, 0.0)
    low = zp < eps
    value = np.where(low, zp**3 / (3 * eps), zp**2 - eps * zp + eps**2 / 3)
    d1 = np.where(low, zp**2 / eps, 2 * zp - eps)
    d2 = np.where(low, 2 * zp / eps, 2.0)
    return value, d1, d2


@dataclass(frozen=True)
class ObstaclePenalty:
    """``weight * sum_obstacles hinge(margin + buffer - signed distance)`` at the midpoints."""

    field: Clearance
    weight: float
    n: int

    def _terms(self, xb: np.ndarray, order: int):
        f = self.field
        c, g, H = f.derivatives(f.pose(xb), order)
        z = f.buffers - c
        return hinge(z, f.buffers) + (g, H)

    def value(self, xb: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The penalty at the midpoints, (K,)."""
        phi = self._terms(xb, 0)[0]
        return self.weight * np.sum(phi, axis=1)

    def derivatives(self, xb, w, J, S, order):
        """Gradient and Hessian in z = (x, v): only the pose coordinates of x are non-zero."""
        _, d1, d2, g, H = self._terms(xb, order)
        K, idx = len(xb), self.field.pose_index
        gz = np.zeros((K, 2 * self.n))
        gz[:, idx] = -self.weight * np.einsum('ko,kod->kd', d1, g)
        if order < 2:
            return gz, None
        Hz = np.zeros((K, 2 * self.n, 2 * self.n))
        Hp = self.weight * (np.einsum('ko,koa,kob->kab', d2, g, g)
                            - np.einsum('ko,koab->kab', d1, H))
        Hz[:, idx[:, None], idx[None, :]] = Hp
        return gz, Hz


@dataclass(frozen=True)
class ControlPenalty:
    """``weight * sum_i hinge(u_i - hi_i') + hinge(lo_i' - u_i)`` on the extracted control.

    ``u = c`` (the control part of w) for a fixed T and ``u = c / a`` for a free T, where ``a``
    is the midpoint's time scale; ``lo'``, ``hi'`` are the bounds tightened by a buffer.
    """

    bounds: np.ndarray
    weight: float
    control_slice: slice
    n: int
    scale_index: int | None = None

    def _control(self, xb: np.ndarray, w: np.ndarray):
        c = w[:, self.control_slice]
        a = np.ones(len(w)) if self.scale_index is None else xb[:, self.scale_index]
        return c / a[:, None], a

    def _hinge(self, u: np.ndarray):
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        eps = BOUND_BUFFER * (hi - lo)
        up = hinge(u - (hi - eps), eps)
        down = hinge((lo + eps) - u, eps)
        return up[0] + down[0], up[1] - down[1], up[2] + down[2]

    def value(self, xb: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The penalty at the midpoints, (K,)."""
        return self.weight * np.sum(self._hinge(self._control(xb, w)[0])[0], axis=1)

    def derivatives(self, xb, w, J, S, order):
        """By the chain rule through ``u = c / a``: du/dz = (dc/dz - u da/dz) / a."""
        u, a = self._control(xb, w)
        _, b1, b2 = self._hinge(u)
        Jc = J[:, self.control_slice]  # (K, m, 2n)
        du = Jc / a[:, None, None]
        if self.scale_index is not None:
            du[:, :, self.scale_index] -= u / a[:, None]
        gz = self.weight * np.einsum('ki,kiz->kz', b1, du)
        if order < 2:
            return gz, None
        Hz = np.einsum('ki,kiy,kiz->kyz', b2, du, du)
        d2u = S[:, self.control_slice] / a[:, None, None, None]
        if self.scale_index is not None:
            s = self.scale_index
            # d2(c/a) = S/a - (dc e_a^T + e_a dc^T)/a^2 + 2 c e_a e_a^T / a^3, c = u a
            cross = Jc / a[:, None, None] ** 2
            d2u[:, :, :, s] -= cross
            d2u[:, :, s, :] -= cross
            d2u[:, :, s, s] += 2 * u / a[:, None] ** 2
        Hz += np.einsum('ki,kiyz->kyz', b1, d2u)
        return gz, self.weight * Hz


# ---------------------------------------------------------------------------------------------
# An initial curve routed around the obstacles


ROUTE_CELLS = {2: 121, 3: 41}
"""Cells along the longest side of the search box, for 2-D and 3-D poses (at least)."""
MAX_ROUTE_CELLS = 501
"""With a map, the search uses the map's cells, up to this many along the longest side."""


def route(field: Clearance, start: np.ndarray, goal: np.ndarray, floor: float = 0.0
          ) -> np.ndarray | None:
    """A polyline of poses from ``start`` to ``goal`` clear of every obstacle, or None.

    Dijkstra (scipy.sparse.csgraph) on a grid of the pose box around start, goal and the
    obstacles, 8- (26-) connected, cells with a clearance below ``floor`` (0, or less for a
    start or goal within a margin) blocked and cells near the
    obstacles made dearer (so the route keeps some room for the flow); then pulled taut: a
    vertex is skipped where the straight segment is no closer to an obstacle than the grid path.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    dim = len(start)
    lo, hi = np.minimum(start, goal), np.maximum(start, goal)
    for c, r in zip(field.centers, field.radii + field.margins):
        lo, hi = np.minimum(lo, c - r), np.maximum(hi, c + r)
    for f in field.fields:
        lo[:2] = np.minimum(lo[:2], f.lo)
        hi[:2] = np.maximum(hi[:2], f.hi)
    span = hi - lo
    pad = 0.25 * max(float(np.max(span)), 1e-3)
    lo, hi = lo - pad, hi + pad
    cells = ROUTE_CELLS.get(dim, 41)
    if field.fields:  # a map: its own cells, up to MAX_ROUTE_CELLS a side
        cells = max(cells, min(MAX_ROUTE_CELLS, int(np.max(hi - lo) / field.fields[0].res) + 1))
    h = float(np.max(hi - lo)) / (cells - 1)
    shape = tuple(int(np.ceil((b - a) / h)) + 1 for a, b in zip(lo, hi))
    axes = [a + h * np.arange(k) for a, k in zip(lo, shape)]
    centres = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, dim)
    clear = np.min(field.derivatives(centres)[0], axis=1)
    index = np.arange(centres.shape[0]).reshape(shape)
    ends = [int(index[tuple(np.clip(np.rint((p - lo) / h).astype(int), 0,
                                    np.array(shape) - 1))]) for p in (start, goal)]
    free = clear >= floor
    free[ends] = True
    soft = 1.0 + 2.0 * np.exp(-np.maximum(clear, 0.0) / (3 * h))
    rows, cols, weights = [], [], []
    for off in np.ndindex(*(3,) * dim):
        step = np.array(off) - 1
        if tuple(step) <= (0,) * dim:  # each undirected edge once
            continue
        src = index[tuple(slice(max(0, -s), k - max(0, s)) for s, k in zip(step, shape))]
        dst = index[tuple(slice(max(0, s), k - max(0, -s)) for s, k in zip(step, shape))]
        a, b = src.ravel(), dst.ravel()
        ok = free[a] & free[b]
        rows.append(a[ok])
        cols.append(b[ok])
        weights.append(h * np.linalg.norm(step) * 0.5 * (soft[a[ok]] + soft[b[ok]]))
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(centres.shape[0],) * 2).tocsr()
    dist, pred = dijkstra(graph, directed=False, indices=ends[0], return_predecessors=True)
    if not np.isfinite(dist[ends[1]]):
        return None
    path = [ends[1]]
    while path[-1] != ends[0]:
        path.append(int(pred[path[-1]]))
    points = centres[path[::-1]]
    points[0], points[-1] = start, goal
    return _pull_taut(field, points, clear[path[::-1]], h)


def _pull_taut(field: Clearance, points: np.ndarray, clear: np.ndarray, h: float) -> np.ndarray:
    """Skip vertices of a polyline where the shortcut keeps the clearance the path had."""
    out, i = [points[0]], 0
    while i < len(points) - 1:
        j = len(points) - 1
        while j > i + 1:
            a, b = points[i], points[j]
            k = max(2, int(np.ceil(np.linalg.norm(b - a) / (0.5 * h))))
            samples = a + np.linspace(0, 1, k)[:, None] * (b - a)
            need = min(float(np.min(clear[i:j + 1])), 2 * h)
            if np.min(field.derivatives(samples)[0]) >= need:
                break
            j -= 1
        out.append(points[j])
        i = j
    return np.array(out)


def resample(polyline: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Points along a polyline at fractions ``u`` (0..1) of its length, (len(u), dim)."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s = s / s[-1] if s[-1] > 0 else np.linspace(0, 1, len(s))
    return np.stack([np.interp(u, s, polyline[:, i]) for i in range(polyline.shape[1])], axis=1)
