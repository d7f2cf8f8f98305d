"""Right without tuning: default settings meet the tolerance, or the plan says it could not.

References are independent of the planner: the paper's parallel-parking optimum from a PMP
shooting solve (bench/collocation.py's docstring), analytic optima, and the integrated path
recomputed here with scipy's solve_ivp from the returned controls.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import aghf_planner as ap
from aghf_planner.flow import Discretization
from aghf_planner.model import flow_model
from aghf_planner.planner import fixed_mask, initial_curve
from aghf_planner.stages import refine_grid
from aghf_planner.sweep import sweep_terminal_time
from aghf_planner.systems import complement_columns

PROBLEMS = Path(__file__).parent / 'data' / 'problems'
PARKING_T, PARKING_E = 1.406996, 21.160663  # the local optimum (PMP shooting)


def integrate_controls(result: ap.PlanResult, f) -> np.ndarray:
    """The returned controls (linear between nodes) through ``f(x, u)`` by solve_ivp."""
    def rhs(t, x):
        u = [np.interp(t, result.time, result.controls[:, j])
             for j in range(result.controls.shape[1])]
        return f(x, u)

    sol = solve_ivp(rhs, (result.time[0], result.time[-1]), result.states[0], rtol=1e-10,
                    atol=1e-12, max_step=float(np.min(np.diff(result.time))))
    return sol.y[:, -1]


def unicycle(x, u):
    return [np.cos(x[2]), np.sin(x[2]), u[0]]


@pytest.mark.parametrize('guess', [0.7, 2.0, 6.0, 10.0, 11.3])
def test_parking_reaches_the_papers_optimum_from_any_guess(guess):
    # 10 is the paper's own T_g; from 8 up the flow runs away to ever wider loops and the
    # planner restarts from halved guesses.
    r = ap.plan({**ap.EXAMPLES['parallel_parking'], 'terminal_time': guess})
    assert r.success and r.status is ap.PlanStatus.CONVERGED, r.message
    assert r.terminal_time == pytest.approx(PARKING_T, rel=2e-3)
    assert r.energy == pytest.approx(PARKING_E, rel=5e-3)
    tol = r.settings['tolerance']
    assert r.endpoint_error <= tol
    assert np.max(np.abs(integrate_controls(r, unicycle) - [0, 1, 0])) <= 1.5 * tol


def test_a_runaway_guess_is_restarted_and_says_so():
    # From the paper's T_g = 10 the flow alone (no coarse grid) runs away to ever wider loops;
    # the coarse grid's implicit-Euler steps reach the local optimum from it directly.
    flow_alone = ap.plan({**ap.EXAMPLES['parallel_parking'], 'terminal_time': 10.0},
                         coarse_grid_points=0)
    assert 'ran away' in flow_alone.message
    assert 'restarted from terminal_time 5' in flow_alone.message
    direct = ap.plan({**ap.EXAMPLES['parallel_parking'], 'terminal_time': 10.0})
    assert direct.success and 'ran away' not in direct.message
    for r in (flow_alone, direct):
        assert r.terminal_time == pytest.approx(PARKING_T, rel=1e-3)


def test_a_free_time_problem_without_a_minimum_fails_clearly():
    # A rest-to-rest double integrator has E = 12 / T^3: no minimum, whatever the guess.
    r = ap.plan({'system': 'double_integrator', 'start': [0, 0], 'goal': [1, 0],
                 'terminal_time': 2.0, 'free_terminal_time': True})
    assert not r.success and r.status is ap.PlanStatus.MAX_S_REACHED
    assert 'runs away' in r.message and 'guesses 2, 1, 0.5' in r.message


@pytest.mark.parametrize('goal, T', [([5.0, 0.0, 0.0], 1.0), ([0.0, 1.0, 0.0], 1.0)],
                         ids=['too far', 'too tight'])
def test_an_unreachable_fixed_time_goal_is_never_converged(goal, T):
    # The unicycle moves at unit speed: 5 m in 1 s, or a sideways shift of 1 with the path
    # length 1, cannot be done; the plan must not claim it.
    r = ap.plan({'system': 'unicycle', 'start': [0, 0, 0], 'goal': goal, 'terminal_time': T},
                timeout=30)
    assert not r.success and r.status is ap.PlanStatus.ENDPOINT_MISSED, r.message
    assert 'misses the goal' in r.message and 'terminal_time' in r.message
    assert r.time.size and r.endpoint_error > r.settings['tolerance']  # the path still comes


@pytest.mark.parametrize('enforce', ['multipliers', 'penalty'])
def test_both_ways_of_enforcing_the_dynamics_meet_the_tolerance(enforce):
    r = ap.plan('parallel_parking', enforce=enforce)
    assert r.success, r.message
    assert r.endpoint_error <= r.settings['tolerance']
    assert r.energy == pytest.approx(PARKING_E, rel=5e-3)
    kinds = {stage['kind'] for stage in r.stats['stages'][1:]}
    assert kinds and all(enforce in kind for kind in kinds)


def test_a_tighter_tolerance_is_met_by_the_stages():
    r = ap.plan('parallel_parking', tolerance=1e-5)
    assert r.success, r.message
    assert r.endpoint_error <= 1e-5
    assert {'shooting', 'grid'} & {stage['kind'] for stage in r.stats['stages']}
    assert r.energy == pytest.approx(PARKING_E, rel=1e-3)


def test_a_refined_grid_carries_the_curve_and_the_multipliers():
    problem = ap.load_problem('parallel_parking')
    model = flow_model(problem.system, True, complement_columns(problem.system, np.zeros((1, 3))))
    grid = np.linspace(0.0, 1.0, 11)
    disc = Discretization(model, grid, fixed_mask(problem, model, 11), 1000.0)
    disc.shift[:, 0] = np.sin(np.arange(10))
    X = initial_curve(problem, model, grid)
    new, X_new = refine_grid(disc, X, 31, lambda N: fixed_mask(problem, model, N))
    assert new.N == 31 and X_new.shape == (31, model.n)
    assert np.allclose(X_new[::3], X)  # the old nodes are new nodes, the line stays a line
    mid_old, mid_new = (grid[:-1] + grid[1:]) / 2, (new.grid[:-1] + new.grid[1:]) / 2
    assert np.allclose(new.shift[:, 0], np.interp(mid_new, mid_old, disc.shift[:, 0]))
    assert np.array_equal(new.d, disc.d)


def test_the_old_endpoint_tolerance_key_is_read_as_tolerance():
    problem = ap.load_problem({**ap.EXAMPLES['parallel_parking'],
                               'solver': {'endpoint_tolerance': 0.02}})
    assert problem.solver.tolerance == 0.02


def test_the_energy_sweep_follows_one_family_with_the_free_plan_at_its_minimum():
    problem = ap.load_problem('parallel_parking')
    free = ap.plan(problem)
    points = sweep_terminal_time(problem, np.linspace(1.2, 2.4, 7), free)
    assert all(p.success for p in points), [p.message for p in points if not p.success]
    energies = np.array([p.energy for p in points])
    # One family: no jump between basins (planned from the straight line, E went 22 -> 82).
    assert np.max(np.abs(np.diff(energies))) < 0.2 * np.min(energies)
    assert free.energy <= np.min(energies) + 1e-6


def test_a_failed_sweep_point_is_marked_and_the_walk_goes_on():
    problem = ap.load_problem('parallel_parking')
    points = sweep_terminal_time(problem, [1.0, 1.4, 1.8], ap.plan(problem))
    assert [p.success for p in points] == [False, True, True]  # T = 1 is infeasible


@pytest.mark.parametrize('problem, coarse_settles', [
    ({**ap.EXAMPLES['parallel_parking'], 'terminal_time': 2.0}, True),
    (PROBLEMS / 'cartpole_swing.yaml', False)], ids=['parking', 'cartpole swing'])
def test_the_snapshots_show_one_flow_whichever_path_settles(problem, coarse_settles):
    # For the cart-pole swing the coarse attempt does not settle and scipy's flow takes over:
    # the snapshots the coarse attempt made are dropped, so s never goes back.
    snaps = []
    r = ap.plan(problem, on_snapshot=snaps.append, timeout=60)
    assert r.success, r.message
    assert ('on 13 nodes' in r.message) is coarse_settles
    flow = [snap for snap in snaps if snap.stage == 0]
    assert flow[0].s == 0.0 and [snap.s for snap in flow] == sorted(snap.s for snap in flow)
    assert [snap.s for snap in flow].count(0.0) == 1
    assert [snap.stage for snap in snaps[len(flow):]] == list(range(1, len(snaps) - len(flow) + 1))
