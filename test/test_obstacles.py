"""Plans that keep clear of obstacles and respect control bounds (issue 13).

Every plan is checked independently: the test integrates the returned controls itself (scipy's
solve_ivp, controls linear between samples, from the problem's start) and measures the clearance
of that path against the obstacles itself (discs analytically, the occupancy grid by the free
rectangles it was built from).
"""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import aghf_planner as ap
from aghf_planner.errors import ProblemError
from aghf_planner.obstacles import Clearance, Disc, Obstacles, OccupancyMap, route
from aghf_planner.problem import load_problem

DENSE = 2000


def unicycle(x, u):
    return np.array([np.cos(x[2]), np.sin(x[2]), u[0]])


def dynamic_unicycle(x, u):
    return np.array([x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), x[4], u[0], u[1]])


def double_integrator(x, u):
    return np.array([x[1], u[0]])


def integrate(result, start, dynamics):
    """The path the returned controls drive, dense in time, integrated independently."""
    t, u = result.time, result.controls

    def rhs(tt, x):
        return dynamics(x, np.array([np.interp(tt, t, u[:, j]) for j in range(u.shape[1])]))

    sol = solve_ivp(rhs, (t[0], t[-1]), np.array(start, dtype=float),
                    t_eval=np.linspace(t[0], t[-1], DENSE), rtol=1e-10, atol=1e-12,
                    max_step=(t[-1] - t[0]) / 400)
    assert sol.success
    return sol.y.T


def disc_clearance(path, discs):
    """Smallest |p - c| - r - margin along the path (x, y in the first two states)."""
    return min(float(np.min(np.hypot(path[:, 0] - d['center'][0], path[:, 1] - d['center'][1])
                            - d['radius'] - d['margin'])) for d in discs)


def assert_reaches(result, path, goal, tol=0.02):
    assert np.max(np.abs(path[-1] - np.array(goal))) <= tol, (path[-1], goal)


# ---- discs -----------------------------------------------------------------------------------

PARKING_DISC = [{'center': [0.0, 0.5], 'radius': 0.2, 'margin': 0.05}]
PARKING = {'system': 'unicycle', 'start': [0, 0, 0], 'goal': [0, 1, 0], 'terminal_time': 2.0,
           'free_terminal_time': True}


@pytest.fixture(scope='module')
def parking_around_a_disc():
    return ap.plan({**PARKING, 'obstacles': PARKING_DISC}, timeout=120)


def test_parking_with_a_disc_between_start_and_goal_keeps_clear(parking_around_a_disc):
    r = parking_around_a_disc
    assert r.status is ap.PlanStatus.CONVERGED, r.message
    path = integrate(r, PARKING['start'], unicycle)
    assert_reaches(r, path, PARKING['goal'])
    # the straight line crosses the disc's centre; the path keeps its margin (a few mm of
    # integration and sampling difference) and never touches it
    assert disc_clearance(path, PARKING_DISC) >= -5e-3
    assert disc_clearance(path, [{**PARKING_DISC[0], 'margin': 0.0}]) > 0.03
    assert r.stats['clearance'] >= 0
    assert r.stats['clearance'] == pytest.approx(disc_clearance(path, PARKING_DISC), abs=5e-3)


def test_parking_around_a_disc_costs_more_than_without(parking_around_a_disc):
    free = ap.plan(PARKING)
    assert free.status is ap.PlanStatus.CONVERGED
    assert disc_clearance(integrate(free, PARKING['start'], unicycle), PARKING_DISC) < 0
    assert parking_around_a_disc.energy > free.energy


GAP_DISCS = [{'center': [1.5, 1.3], 'radius': 0.7, 'margin': 0.05},
             {'center': [1.5, -0.1], 'radius': 0.4, 'margin': 0.05}]


def test_dynamic_unicycle_goes_through_the_gap_between_two_discs():
    start, goal = [0, 0.8, 0, 0, 0], [3, 0.8, 0, 0, 0]
    r = ap.plan({'system': 'dynamic_unicycle', 'start': start, 'goal': goal,
                 'terminal_time': 4.0, 'obstacles': GAP_DISCS}, timeout=120)
    assert r.status is ap.PlanStatus.CONVERGED, r.message
    path = integrate(r, start, dynamic_unicycle)
    assert_reaches(r, path, goal)
    assert disc_clearance(path, GAP_DISCS) >= -5e-3
    # through the gap (0.3 < y < 0.6 at x = 1.5), not around either disc
    at_gap = path[np.argmin(np.abs(path[:, 0] - 1.5)), 1]
    assert 0.3 < at_gap < 0.6


POINT_3D = {'name': 'point3', 'states': ['x', 'y', 'z', 'vx', 'vy', 'vz'],
            'controls': ['ax', 'ay', 'az'], 'drift': ['vx', 'vy', 'vz', 0, 0, 0],
            'inputs': [[0, 0, 0], [0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]}


def test_a_point_in_space_goes_round_a_sphere_on_its_way():
    sphere = {'center': [1.0, 0.0, 0.0], 'radius': 0.4, 'margin': 0.05}
    start, goal = [0.0] * 6, [2.0, 0, 0, 0, 0, 0]
    r = ap.plan({'system': POINT_3D, 'start': start, 'goal': goal, 'terminal_time': 2.0,
                 'obstacles': [sphere]}, timeout=120)
    assert r.status is ap.PlanStatus.CONVERGED, r.message
    path = integrate(r, start, lambda x, u: np.concatenate([x[3:], u]))
    assert_reaches(r, path, goal)
    distance = np.linalg.norm(path[:, :3] - sphere['center'], axis=1) - 0.45
    assert np.min(distance) >= -5e-3


# ---- control bounds --------------------------------------------------------------------------

def bounded_rest_to_rest(T, distance=1.0):
    """The minimum-energy double integrator rest to rest with |u| <= 1, analytically.

    By the maximum principle u = sat(k (T/2 - t)) (linear costate, saturated); the symmetry
    gives v(T) = 0 for every k, and k is fixed by p(T) = distance.
    """
    t = np.linspace(0, T, 20001)

    def ends(k):
        u = np.clip(k * (T / 2 - t), -1, 1)
        v = np.concatenate([[0], np.cumsum((u[1:] + u[:-1]) / 2 * np.diff(t))])
        p = np.concatenate([[0], np.cumsum((v[1:] + v[:-1]) / 2 * np.diff(t))])
        return p[-1], np.trapezoid(u**2, t)

    k = brentq(lambda k: ends(k)[0] - distance, 1e-6, 1e4)
    return ends(k)[1], k


@pytest.mark.parametrize('bounds', [1.0, [[-1.0, 1.0]]])
def test_double_integrator_with_a_bound_that_it_needs(bounds):
    T, start, goal = 2.2, [0, 0], [1, 0]
    problem = {'system': 'double_integrator', 'start': start, 'goal': goal, 'terminal_time': T}
    free = ap.plan(problem)
    assert np.max(np.abs(free.controls)) > 1.1  # unbounded: 6/T^2 = 1.24
    r = ap.plan({**problem, 'control_bounds': bounds})
    assert r.status is ap.PlanStatus.CONVERGED, r.message
    assert np.max(np.abs(r.controls)) <= 1.0
    assert r.stats['bounds_hold'] is True
    path = integrate(r, start, double_integrator)
    assert_reaches(r, path, goal, tol=0.01)
    energy, _ = bounded_rest_to_rest(T)
    assert energy > free.energy
    assert r.energy == pytest.approx(energy, rel=0.02)


def test_bounds_hold_for_a_free_terminal_time():
    r = ap.plan({'system': 'unicycle', 'start': [0, 0, 0], 'goal': [1, 0.5, 0],
                 'terminal_time': 2.0, 'free_terminal_time': True, 'control_bounds': 2.0})
    assert r.status is ap.PlanStatus.CONVERGED, r.message
    assert np.max(np.abs(r.controls)) <= 2.0
    assert_reaches(r, integrate(r, [0, 0, 0], unicycle), [1, 0.5, 0])


# ---- an occupancy grid: a corridor with a turn -----------------------------------------------

RESOLUTION = 0.05
CORRIDOR = [(0.2, 3.8, 0.2, 0.8), (3.2, 3.8, 0.2, 3.8)]  # free rectangles x0, x1, y0, y1
INFLATION = 0.1


def corridor_grid(walls=()):
    """An 80 x 80 occupancy grid (rows along y) free inside CORRIDOR, occupied elsewhere."""
    c = (np.arange(80) + 0.5) * RESOLUTION
    X, Y = np.meshgrid(c, c)
    free = np.zeros(X.shape, dtype=bool)
    for x0, x1, y0, y1 in CORRIDOR:
        free |= (X > x0) & (X < x1) & (Y > y0) & (Y < y1)
    for x0, x1 in walls:
        free &= ~((X > x0) & (X < x1))
    return np.where(free, 0, 100).astype(np.int8)


def grid_distance(path, grid):
    """Each point's exact distance to the occupied cells (as squares) and the map's edge."""
    rows, cols = np.nonzero(grid >= 50)
    lo = np.column_stack([cols, rows]) * RESOLUTION
    out = np.empty(len(path))
    for i in range(0, len(path), 200):
        p = path[i:i + 200, None, :2]
        gap = np.maximum(np.maximum(lo - p, p - (lo + RESOLUTION)), 0.0)
        out[i:i + 200] = np.min(np.hypot(gap[..., 0], gap[..., 1]), axis=1)
    size = np.array(grid.shape[::-1]) * RESOLUTION
    edge = np.min(np.concatenate([path[:, :2], size - path[:, :2]], axis=1), axis=1)
    return np.minimum(out, edge)


CORRIDOR_PROBLEM = {'system': 'dynamic_unicycle', 'start': [0.5, 0.5, 0, 0, 0],
                    'goal': [3.5, 3.3, np.pi / 2, 0, 0], 'terminal_time': 8.0}


def grid_obstacle(grid):
    return {'grid': grid, 'resolution': RESOLUTION, 'origin': [0.0, 0.0], 'threshold': 50,
            'inflation': INFLATION}


@pytest.mark.parametrize('as_list', [True, False])
def test_corridor_with_a_turn_on_an_occupancy_grid(as_list):
    grid = corridor_grid()
    r = ap.plan({**CORRIDOR_PROBLEM,
                 'obstacles': [grid_obstacle(grid.tolist() if as_list else grid)]},
                timeout=120)
    assert r.status is ap.PlanStatus.CONVERGED, r.message
    path = integrate(r, CORRIDOR_PROBLEM['start'], dynamic_unicycle)
    assert_reaches(r, path, CORRIDOR_PROBLEM['goal'])
    # the straight line cuts through the walls; the plan keeps the inflation (to within the
    # grid's half cell) and never touches a wall
    distance = grid_distance(path, grid)
    assert np.min(distance) >= INFLATION - RESOLUTION / 2
    assert r.stats['clearance'] >= 0


# ---- impossible problems ---------------------------------------------------------------------

def test_goal_inside_an_obstacle_is_refused_up_front():
    r = ap.plan({**PARKING, 'obstacles': [{'center': [0.0, 1.1], 'radius': 0.2}]})
    assert r.status is ap.PlanStatus.INVALID_PROBLEM
    assert r.message.startswith('goal: inside disc 0')
    assert '\n' not in r.message


def test_start_within_a_margin_plans_no_closer_than_it_starts():
    # a robot parked 2 cm from a disc whose margin is 10 cm: it may leave, never come closer
    disc = {'center': [0.0, 0.32], 'radius': 0.3, 'margin': 0.1}
    start, goal = [0, 0, 0, 0, 0], [2.0, 0.5, 0, 0, 0]
    r = ap.plan({'system': 'dynamic_unicycle', 'start': start, 'goal': goal,
                 'terminal_time': 4.0, 'obstacles': [disc]}, timeout=120)
    assert r.status is ap.PlanStatus.CONVERGED, r.message
    path = integrate(r, start, dynamic_unicycle)
    assert_reaches(r, path, goal)
    assert disc_clearance(path, [disc]) >= -0.08 - 5e-3
    assert r.stats['clearance'] >= -0.08 - 1e-9


def test_walled_off_goal_fails_clearly():
    r = ap.plan({**CORRIDOR_PROBLEM, 'obstacles': [grid_obstacle(corridor_grid([(2.0, 2.2)]))]})
    assert not r.success and r.status is ap.PlanStatus.ENDPOINT_MISSED
    assert 'walled off' in r.message


def test_goal_out_of_reach_clear_of_the_obstacles_is_not_converged():
    # a route exists, but 0.8 s is too short to go round the disc and stop
    r = ap.plan({'system': 'dynamic_unicycle', 'start': [0, 0, 0, 0, 0],
                 'goal': [2, 0, 0, 0, 0], 'terminal_time': 0.8,
                 'obstacles': [{'center': [1.0, 0.0], 'radius': 0.6, 'margin': 0.05}]},
                timeout=120)
    assert not r.success
    assert r.status is ap.PlanStatus.ENDPOINT_MISSED
    assert r.states.size  # the path is returned
    path = integrate(r, [0, 0, 0, 0, 0], dynamic_unicycle)
    hits = disc_clearance(path, [{'center': [1.0, 0.0], 'radius': 0.6, 'margin': 0.05}]) < 0
    missed = np.max(np.abs(path[-1] - [2, 0, 0, 0, 0])) > 0.05
    assert hits or missed


# ---- the answer and the file -----------------------------------------------------------------

def test_plan_json_tells_clearance_and_stages(parking_around_a_disc):
    data = json.loads(json.dumps(parking_around_a_disc.to_dict(), allow_nan=False))
    stats = data['stats']
    assert stats['clearance'] >= 0 and stats['min_distance'] >= 0.05
    assert stats['constraint_stages'][-1]['clearance'] == stats['clearance']
    from aghf_planner.cli import summary

    assert f"clearance = {stats['clearance']:.3g}" in summary(parking_around_a_disc)


@pytest.mark.parametrize('spec, field', [
    ({'obstacles': {'center': [0, 0]}}, 'obstacles: expected a list'),
    ({'obstacles': [{'center': [0, 0]}]}, "obstacles[0]: missing key 'radius'"),
    ({'obstacles': [{'center': [0], 'radius': 1}]}, 'obstacles[0].center'),
    ({'obstacles': [{'center': [0, 0], 'radius': -1}]}, 'obstacles[0].radius'),
    ({'obstacles': [{'center': [0, 0], 'radius': 1, 'margin': 'x'}]}, 'obstacles[0].margin'),
    ({'obstacles': [{'center': [0, 0], 'radius': 1, 'color': 1}]}, 'obstacles[0]: unknown'),
    ({'obstacles': [{'center': [0, 0, 0], 'radius': 1}]}, 'obstacles: the system has no pose z'),
    ({'obstacles': [{'grid': [[0, 0], [0]], 'resolution': 1}]}, 'obstacles[0].grid'),
    ({'obstacles': [{'grid': [[0, 0], [0, 0]]}]}, "obstacles[0]: missing key 'resolution'"),
    ({'obstacles': [{'grid': [[0, 0], [0, 0]], 'resolution': 0}]}, 'obstacles[0].resolution'),
    ({'obstacles': [{'grid': [[0, 'a'], [0, 0]], 'resolution': 1}]}, 'obstacles[0].grid'),
    ({'obstacles': [{'grid': np.zeros((3000, 3000)), 'resolution': 1}]},
     'obstacles[0].grid: 9000000 cells is over the limit'),
    ({'obstacles': [{'center': [0, 0], 'radius': 1}] * 300}, 'obstacles: 300 obstacles'),
    ({'obstacles': [{'center': [1e9, 0], 'radius': 1}]}, 'obstacles[0].center[0]: 1e+09 is over'),
    ({'control_bounds': 1e300}, 'control_bounds: 1e+300 is over'),
    ({'control_bounds': -1}, 'control_bounds: u_max must be positive'),
    ({'control_bounds': [[1, -1]]}, 'control_bounds[0]: expected lo < hi'),
    ({'control_bounds': [[-1, 1], [-1, 1]]}, 'control_bounds: expected 1 entries'),
    ({'control_bounds': [[-1, 1, 2]]}, 'control_bounds[0]: expected [lo, hi]'),
])
def test_bad_obstacles_and_bounds_are_one_line_errors_naming_the_field(spec, field):
    with pytest.raises(ProblemError) as err:
        load_problem({**PARKING, 'goal': [5, 5, 0], **spec})
    assert str(err.value).startswith(field), str(err.value)
    assert '\n' not in str(err.value) and len(str(err.value)) < 300


def test_problem_file_with_obstacles_and_bounds(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\nterminal_time: 2\n'
                    'free_terminal_time: true\n'
                    'obstacles: [{center: [0.0, 0.5], radius: 0.2, margin: 0.05}]\n'
                    'control_bounds: [[-8.0, 8.0]]\n')
    p = load_problem(str(path))
    assert p.obstacles.discs == (Disc((0.0, 0.5), 0.2, 0.05),)
    assert p.control_bounds.tolist() == [[-8.0, 8.0]]
    assert p.describe()['obstacles'] == PARKING_DISC


# ---- the geometry ----------------------------------------------------------------------------

def test_grid_signed_distance_matches_the_walls():
    grid = corridor_grid()
    field = Clearance(Obstacles(maps=(OccupancyMap(grid.astype(float), RESOLUTION),)), (0, 1))
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(0.3, 3.0, 200), rng.uniform(0.25, 0.75, 200)])
    error = field.derivatives(p)[0][:, 0] - grid_distance(p, grid)
    # near the walls within a tenth of a cell; half a cell at most, where the spline rounds the
    # ridge of the distance (the corridor's middle), and there on the safe side
    assert np.max(error) < 0.1 * RESOLUTION
    assert np.max(np.abs(error)) < 0.5 * RESOLUTION


def test_route_goes_around_a_disc():
    field = Clearance(Obstacles(discs=(Disc((0.5, 0.0), 0.3, 0.05),)), (0, 1))
    line = route(field, np.array([0.0, 0.0]), np.array([1.0, 0.0]))
    dense = np.concatenate([a + np.linspace(0, 1, 50)[:, None] * (b - a)
                            for a, b in zip(line[:-1], line[1:])])
    assert np.min(field.derivatives(dense)[0]) >= 0
    assert np.allclose(line[0], [0, 0]) and np.allclose(line[-1], [1, 0])


def test_plots_draw_the_obstacles(parking_around_a_disc, tmp_path):
    from aghf_planner.plotting import write_plots

    grid = {'grid': corridor_grid(), 'resolution': RESOLUTION, 'origin': [-2.0, -2.0]}
    plain = write_plots(parking_around_a_disc, [], tmp_path / 'plain')
    drawn = write_plots(parking_around_a_disc, [], tmp_path / 'drawn', PARKING_DISC + [grid])
    assert [p.name for p in plain] == [p.name for p in drawn] and drawn
    assert (tmp_path / 'plain' / 'path.png').read_bytes() != (
        tmp_path / 'drawn' / 'path.png').read_bytes()


scalars = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.text(max_size=5),
                    st.floats(allow_nan=True, allow_infinity=True))
junk = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4),
    st.dictionaries(st.sampled_from(['center', 'radius', 'margin', 'grid', 'resolution',
                                     'origin', 'threshold', 'inflation', 'x']), inner,
                    max_size=5)), max_leaves=20)


@settings(max_examples=300, deadline=None, database=None)
@given(obstacles=junk, bounds=junk)
def test_any_obstacles_and_bounds_load_or_fail_with_one_line(obstacles, bounds):
    try:
        p = load_problem({**PARKING, 'goal': [5, 5, 0], 'obstacles': obstacles,
                          'control_bounds': bounds})
    except ProblemError as exc:
        assert '\n' not in str(exc) and len(str(exc)) < 400
        assert str(exc).split(':')[0].split('[')[0].split('.')[0] in (
            'obstacles', 'control_bounds')
    else:
        assert p.control_bounds is None or p.control_bounds.shape == (1, 2)


def test_clearance_derivatives_match_finite_differences():
    grid = np.zeros((40, 60))
    grid[10:20, 20:30] = 100
    field = Clearance(Obstacles((Disc((0.2, 0.3), 0.1, 0.05),),
                                (OccupancyMap(grid, 0.05, (-1.0, -1.0), 50, 0.1),)), (0, 1))
    p = np.random.default_rng(0).uniform(-1.5, 2.5, (200, 2))  # inside the map and beyond it
    _, g, H = field.derivatives(p, 2)
    e = 1e-6
    for i in range(2):
        dp = np.eye(2)[i] * e
        (v1, g1, _), (v0, g0, _) = field.derivatives(p + dp, 2), field.derivatives(p - dp, 2)
        assert np.max(np.abs((v1 - v0) / (2 * e) - g[:, :, i])) < 1e-6
        assert np.max(np.abs((g1 - g0) / (2 * e) - H[:, :, :, i])) < 1e-5


@pytest.mark.parametrize('free_time', [False, True])
def test_action_with_penalties_has_the_gradient_and_hessian_of_finite_differences(free_time):
    from aghf_planner.constraints import KeepClear
    from aghf_planner.flow import Discretization
    from aghf_planner.model import flow_model
    from aghf_planner.planner import fixed_mask, initial_curve
    from aghf_planner.systems import complement_columns

    problem = load_problem({**PARKING, 'free_terminal_time': free_time,
                            'obstacles': [{'center': [0.05, 0.5], 'radius': 0.2}],
                            'control_bounds': 1.0})
    model = flow_model(problem.system, free_time,
                       complement_columns(problem.system, np.array(problem.start)))
    N = 12
    grid = np.linspace(0, 1, N)
    X = initial_curve(problem, model, grid) + np.random.default_rng(1).normal(0, 0.1,
                                                                              (N, model.n))
    disc = Discretization(model, grid, fixed_mask(problem, model, N), 1000.0,
                          KeepClear.of(problem, model).terms(100.0, 10.0))
    xb, v = disc.midpoints(X)
    assert all(np.max(t.value(xb, disc.residual(X))) > 0 for t in disc.terms)  # both active
    g, blocks = disc.gradient(X, with_hessian=True)
    H = disc.sparse(blocks).toarray()
    e = 1e-6
    for k in range(X.size):
        dX = np.zeros(X.size)
        dX[k] = e
        up, down = (X.ravel() + dX).reshape(X.shape), (X.ravel() - dX).reshape(X.shape)
        fd = (disc.action(up) - disc.action(down)) / (2 * e)
        assert fd == pytest.approx(g.ravel()[k], rel=1e-5, abs=1e-5)
        fd_row = (disc.gradient(up) - disc.gradient(down)).ravel() / (2 * e)
        np.testing.assert_allclose(fd_row, H[:, k], rtol=1e-5, atol=1e-4 * np.max(np.abs(H)))


@pytest.mark.parametrize('a, b, expected', [
    ((0.0, 0.0), (2.0, 0.0), -0.02),            # through the centre, both ends far outside
    ((0.0, 0.01), (2.0, 0.01), 0.01 - 0.02),    # a chord
    ((0.0, 0.5), (2.0, 0.5), 0.5 - 0.02),       # clear: the closest point mid-segment
    ((0.0, 0.0), (0.5, 0.0), 0.25 - 0.02),      # clear: the closest point an end
])
def test_the_clearance_along_a_path_sees_a_disc_between_two_samples(a, b, expected):
    field = Clearance(Obstacles(discs=(Disc((0.75, 0.0), 0.02, 0.0),)), (0, 1))
    states = np.array([a, b])
    assert field.along(states)[0] == pytest.approx(expected, abs=1e-12)
    assert field.minimum(states) >= expected  # the vertices alone may miss it


def test_a_path_through_a_small_disc_between_its_nodes_is_never_converged():
    # a review's case: the straight line at zero control passes the centre of a disc of radius
    # 0.02 between two of its 12 nodes; measured at the nodes, it was CONVERGED
    result = ap.plan({
        'system': {'name': 'xy', 'states': ['x', 'y', 'vx', 'vy'], 'controls': ['ax', 'ay'],
                   'drift': ['vx', 'vy', '0', '0'],
                   'inputs': [['0', '0'], ['0', '0'], ['1', '0'], ['0', '1']]},
        'start': [0, 0, 1, 0], 'goal': [2, 0, 1, 0], 'terminal_time': 2,
        'solver': {'grid_points': 12},
        'obstacles': [{'center': [0.75, 0.0], 'radius': 0.02, 'margin': 0.0}]})
    field = Clearance(Obstacles(discs=(Disc((0.75, 0.0), 0.02, 0.0),)), (0, 1))
    fine = np.linspace(result.time[0], result.time[-1], 2001)
    path = np.column_stack([np.interp(fine, result.time, result.states[:, i]) for i in (0, 1)])
    if result.success:
        assert field.minimum(path) >= 0, result.message
    else:
        assert result.status is ap.PlanStatus.ENDPOINT_MISSED, result.message
        assert result.stats['clearance'] < 0 and 'obstacle' in result.message
