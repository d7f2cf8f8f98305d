"""End-to-end plans against the paper, analytic references and independent integration."""

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from system_zoo import DENSE_COLUMN_3, DENSE_COLUMN_4

import aghf_planner as ap
from aghf_planner.model import flow_model
from aghf_planner.systems import complement_columns, system_from_mapping

PROBLEMS = Path(__file__).parent / 'data' / 'problems'
PAPER_T = 1.4072
PAPER_E = 21.1022


def integrate_controls(result, dynamics):
    """Integrate the returned controls (linear between samples) with scipy, independently."""
    t, u = result.time, result.controls

    def rhs(tt, x):
        uu = np.array([np.interp(tt, t, u[:, j]) for j in range(u.shape[1])])
        return dynamics(x, uu)

    sol = solve_ivp(rhs, (t[0], t[-1]), result.states[0], t_eval=t, rtol=1e-10, atol=1e-12,
                    max_step=(t[-1] - t[0]) / 200)
    return sol.y.T


def unicycle(x, u):
    return np.array([np.cos(x[2]), np.sin(x[2]), u[0]])


@pytest.fixture(scope='module')
def parking():
    return ap.plan('parallel_parking')


def test_parallel_parking_matches_the_paper(parking):
    r = parking
    assert r.success and r.status is ap.PlanStatus.CONVERGED, r.message
    assert r.terminal_time == pytest.approx(PAPER_T, rel=0.01)
    assert r.energy == pytest.approx(PAPER_E, rel=0.02)
    assert r.endpoint_error <= 2e-2


def test_parallel_parking_controls_reproduce_the_path(parking):
    r = parking
    x = integrate_controls(r, unicycle)
    assert np.max(np.abs(x - r.states)) < 1e-4
    goal = np.array([0.0, 1.0, 0.0])
    assert np.max(np.abs(x[-1] - goal)) <= 2e-2
    assert np.allclose(x[0], [0, 0, 0])


def test_parallel_parking_energy_is_the_integral_of_u_squared(parking):
    r = parking
    e = np.trapezoid(r.controls[:, 0] ** 2, r.time)
    assert e == pytest.approx(r.energy, rel=1e-2)


def test_parallel_parking_action_decreases(parking):
    a = parking.action_history[:, 1]
    assert np.all(np.diff(a) <= 1e-9 * a[0])


@pytest.mark.parametrize('name, fewer', [('free_time_parking_x1', True),
                                         ('car_free_start', True), ('drag_boat', False)])
def test_the_coarse_prediction_reaches_the_same_tightened_plan_in_fewer_iterations(
        name, fewer, monkeypatch):
    """A multiplier stage's Newton starts where the coarse grid predicts: the same steady state,
    in fewer iterations where the stage moves the curve far (parking: 6 -> 2)."""
    from aghf_planner import planner

    problem = ap.load_problem(PROBLEMS / f'{name}.yaml')
    predicted = ap.plan(problem)
    monkeypatch.setattr(planner._Run, 'predicted', lambda self, disc, X: None)
    unpredicted = ap.plan(problem)

    def iterations(r):
        return [s['newton_iterations'] for s in r.stats['stages']]

    assert predicted.status is unpredicted.status is ap.PlanStatus.CONVERGED
    assert [s['kind'] for s in predicted.stats['stages']] == [
        s['kind'] for s in unpredicted.stats['stages']]
    assert predicted.energy == pytest.approx(unpredicted.energy, rel=1e-8)
    assert predicted.terminal_time == pytest.approx(unpredicted.terminal_time, rel=1e-8)
    assert (sum(iterations(predicted)) < sum(iterations(unpredicted))) is fewer
    assert sum(iterations(predicted)) <= sum(iterations(unpredicted))


def test_larger_penalty_tightens_the_endpoint():
    r = ap.plan('parallel_parking', penalty=1e4)
    assert r.success, r.message
    assert r.endpoint_error <= 2e-3
    assert r.terminal_time == pytest.approx(PAPER_T, rel=0.01)


@pytest.mark.parametrize('penalty', [1e3, 1e4])
def test_free_final_velocity_matches_the_analytic_energy(penalty):
    problem = ap.load_problem(dict(ap.EXAMPLES['double_integrator_free_velocity'],
                                   solver={'penalty': penalty}))
    r = ap.plan(problem)
    assert r.success, r.message
    # min int a^2 with p(1) = 1, v(0) = 0, v(1) free: a = 3(1 - t), E = 3; with the penalty
    # on p_t = v the discrete optimum is 3 lambda^2 / (lambda + 3)^2.
    penalised = 3 * penalty**2 / (penalty + 3) ** 2
    assert r.energy == pytest.approx(penalised, rel=0.01)
    assert r.energy == pytest.approx(3.0, rel=0.01)
    assert abs(r.controls[-1, 0]) < 0.05 * abs(r.controls[0, 0])
    assert r.controls[0, 0] == pytest.approx(3.0, rel=0.03)


@pytest.mark.parametrize('example', ['parallel_parking', 'double_integrator_free_velocity'])
def test_both_flow_forms_reach_the_same_steady_state(example):
    # Both forms have the same steady states; on these problems they also reach the same one
    # (elsewhere their basins can differ: see the README).
    plain = ap.plan(example, form='plain')
    pre = ap.plan(example, form='preconditioned')
    assert plain.success and pre.success, (plain.message, pre.message)
    assert np.max(np.abs(plain.curve - pre.curve)) < 1e-6
    assert pre.energy == pytest.approx(plain.energy, rel=1e-8)


def test_fixed_time_unicycle_plans_end_to_end():
    r = ap.plan({'system': 'unicycle', 'start': [0, 0, 0], 'goal': [1.2, 0.6, 0.3],
                 'terminal_time': 1.5})
    assert r.success, r.message
    assert r.terminal_time == pytest.approx(1.5)
    x = integrate_controls(r, unicycle)
    assert np.max(np.abs(x[-1] - [1.2, 0.6, 0.3])) < 5e-2
    assert np.max(np.abs(x - r.states)) < 1e-4
    assert r.states.shape == (100, 3) and r.controls.shape == (100, 1)


CUSTOM_YAML = """
system:
  name: pendulum_cart
  states: [q, w]
  controls: [tau]
  parameters: {g: 9.81, l: 0.5}
  drift: [w, -g/l*sin(q)]
  inputs: [[0], [1]]
start: [0, 0]
goal: [0.5, 0]
terminal_time: 1.0
"""


def test_custom_yaml_system_plans_end_to_end(tmp_path):
    path = tmp_path / 'pendulum.yaml'
    path.write_text(CUSTOM_YAML)
    problem = ap.load_problem(path)
    assert problem.system.name == 'pendulum_cart'
    r = ap.plan(problem)
    assert r.success, r.message

    def pendulum(x, u):
        return np.array([x[1], -9.81 / 0.5 * np.sin(x[0]) + u[0]])

    x = integrate_controls(r, pendulum)
    assert np.max(np.abs(x[-1] - [0.5, 0.0])) < 2e-2


BUILTIN_CASES = {
    'dynamic_unicycle': ([0, 0, 0, 1, 0], [1, 0.3, 0, 1, 0], 2.0),
    'double_integrator': ([0, 0], [1, 0], 1.0),
}


@pytest.mark.parametrize('name', sorted(BUILTIN_CASES))
def test_builtin_systems_plan_fixed_time(name):
    start, goal, T = BUILTIN_CASES[name]
    r = ap.plan({'system': name, 'start': start, 'goal': goal, 'terminal_time': T})
    assert r.success, r.message
    model = ap.get_system(name)
    assert r.state_names == model.states and r.states.shape == (len(r.time), model.n)
    assert len(r.time) >= 100  # the default grid, refined where the tolerance needs it
    assert np.max(np.abs(r.states[-1] - goal)) == pytest.approx(r.endpoint_error)
    assert r.endpoint_error <= r.settings['tolerance'] == 1e-3


def test_a_hard_kinematic_car_plan_meets_the_tolerance_or_says_it_missed():
    # Unit speed and a nearly straight 1.2 s motion: the tan(phi) steering makes it stiff. The
    # promise holds either way: success only with the integrated path within the tolerance.
    goal = [1.1, 0.3, 0.4, 0.2]
    r = ap.plan({'system': 'kinematic_car', 'start': [0, 0, 0, 0], 'goal': goal,
                 'terminal_time': 1.2}, timeout=10)
    if r.success:
        assert np.max(np.abs(r.states[-1] - goal)) <= 1e-3
    else:
        assert r.status in (ap.PlanStatus.ENDPOINT_MISSED, ap.PlanStatus.TIMEOUT), r.message
        assert 'misses the goal' in r.message or 'time limit' in r.message


def test_snapshots_start_at_the_initial_curve_and_end_at_the_plan():
    snaps = []
    r = ap.plan('parallel_parking', on_snapshot=snaps.append)
    assert r.success
    assert snaps[0].s == 0.0
    assert np.allclose(snaps[0].states[:, 1], np.linspace(0, 1, 100))
    assert np.allclose(snaps[-1].states, r.curve[:, :3])
    s = [sn.s for sn in snaps]
    assert s == sorted(s) and len(snaps) > 10
    assert snaps[-1].terminal_time == pytest.approx(r.terminal_time)


def test_cancel_stops_the_flow():
    calls = []

    def stop():
        calls.append(1)
        return len(calls) > 3

    r = ap.plan('parallel_parking', should_stop=stop)
    assert r.status is ap.PlanStatus.CANCELLED and not r.success


def test_timeout_stops_the_flow():
    r = ap.plan('parallel_parking', timeout=1e-4)
    assert r.status is ap.PlanStatus.TIMEOUT and not r.success


def test_unreachable_goal_in_fixed_time_is_not_converged():
    # The unicycle moves at unit speed: (5, 0) is out of reach in T = 1.
    r = ap.plan({'system': 'unicycle', 'start': [0, 0, 0], 'goal': [5, 0, 0],
                 'terminal_time': 1.0})
    assert r.status is ap.PlanStatus.ENDPOINT_MISSED and not r.success
    assert 'terminal_time' in r.message


def test_singular_complement_is_an_invalid_system():
    r = ap.plan({'system': {'states': ['x', 'y'], 'controls': ['u'], 'drift': [0, 0],
                            'inputs': [[1], [0]], 'complement': [[1], [0]]},
                 'start': [0, 0], 'goal': [1, 1], 'terminal_time': 1})
    assert r.status is ap.PlanStatus.INVALID_SYSTEM
    assert 'singular' in r.message or 'invertible' in r.message


@pytest.mark.parametrize('drift, inner', [('abs(sqrt(x))*y', 'sqrt(x)'),
                                          ('abs(log(x)) + y', 'log(x)')])
def test_abs_of_a_possibly_complex_value_is_an_invalid_system(drift, inner):
    # sympy cannot tell sqrt(x) or log(x) is real, so the derivative of abs of it stays
    # unevaluated: the answer says what to write instead, not an internal error.
    r = ap.plan({'system': {'states': ['x', 'y'], 'controls': ['u'], 'drift': [drift, 0],
                            'inputs': [[1], [0]]},
                 'start': [1, 0.5], 'goal': [2, 0.5], 'terminal_time': 1})
    assert r.status is ap.PlanStatus.INVALID_SYSTEM, r.message
    assert inner in r.message and 'real' in r.message and '\n' not in r.message


def test_complement_singular_on_the_initial_curve_is_an_invalid_system():
    # F_c = (x, 0) vanishes at x = 0, which the straight line from x = -1 to 1 crosses at its
    # middle node (101 nodes).
    r = ap.plan({'system': {'states': ['x', 'y'], 'controls': ['u'], 'drift': [0, 0],
                            'inputs': [[0], [1]], 'complement': [['x'], [0]]},
                 'start': [-1, 0], 'goal': [1, 0], 'terminal_time': 1,
                 'solver': {'grid_points': 101}})
    assert r.status is ap.PlanStatus.INVALID_SYSTEM
    assert 'singular on the initial curve at t = 0.5' in r.message
    assert 'complement' in r.message


def test_second_plan_of_a_system_reuses_the_derivation():
    from aghf_planner.model import flow_model

    ap.plan('parallel_parking', grid_points=20)
    before = flow_model.cache_info().hits
    ap.plan('parallel_parking', grid_points=20)
    assert flow_model.cache_info().hits == before + 1


@pytest.mark.parametrize('names', [['a', 'tau'], ['_v0', '_u0'], ['x', 'y']])
def test_state_names_never_collide_with_internal_symbols(names):
    # A double integrator against gravity: E(T) = 12/T^3 + T has its minimum at T = sqrt(6)
    # (with no drift, E = 12/T^3 would have none).
    system = {'states': names, 'controls': ['u'], 'drift': [names[1], -1],
              'inputs': [[0], [1]]}
    r = ap.plan({'system': system, 'start': [0, 0], 'goal': [1, 0], 'terminal_time': 1.5,
                 'free_terminal_time': True})
    assert r.success, r.message
    assert r.terminal_time == pytest.approx(6**0.5, rel=1e-2)
    assert r.energy == pytest.approx(12 / 6**1.5 + 6**0.5, rel=1e-2)
    assert r.state_names == tuple(names)
    assert len(set(r.curve_names)) == 4


def test_a_dense_state_dependent_system_derives_quickly():
    # F depends on the state in every row: an orthogonal complement would take minutes to
    # derive; the unit-vector complement keeps it well under a second. Each entry of F depends
    # on one state at most, so F_bar is still inverted in closed form (the numeric inverse:
    # test_a_dense_input_column_plans_through_the_numeric_inverse below).
    system = {'states': ['p', 'q', 'r', 's'], 'controls': ['u'],
              'drift': ['sin(q)', 'cos(r)*p', 's*p', 'sin(p*q)'],
              'inputs': [['1 + sin(p)/10'], ['cos(q)'], ['1/2'], ['1 + r**2']]}
    problem = ap.load_problem({'system': system, 'start': [0, 0, 0, 0],
                               'goal': [0.3, 0.1, 0.1, 0.2], 'terminal_time': 1.5,
                               'free_terminal_time': True})
    r = ap.plan(problem, timeout=60)
    assert r.status not in (ap.PlanStatus.TIMEOUT, ap.PlanStatus.INTERNAL_ERROR), r.message
    assert r.solve_seconds < 30  # a bound on a hang, not a speed test


@pytest.mark.parametrize('system, dynamics, goal, free_time', [
    (*DENSE_COLUMN_3, [1.0, 0.5, 0.0], False),
    (*DENSE_COLUMN_3, [1.0, 0.5, 0.0], True),
    (*DENSE_COLUMN_4, [0.2, 0.0, 0.0, 0.0], False),
], ids=['3_states_fixed_time', '3_states_free_time', '4_states_fixed_time'])
def test_a_dense_input_column_plans_through_the_numeric_inverse(system, dynamics, goal,
                                                                  free_time):
    start = [0.0] * len(goal)
    parsed = system_from_mapping(system)
    columns = complement_columns(parsed, np.array([start, goal]))
    assert flow_model(parsed, free_time, columns).closed_form is None
    r = ap.plan({'system': system, 'start': start, 'goal': goal, 'terminal_time': 2.0,
                 'free_terminal_time': free_time}, timeout=120)
    assert r.success and r.status is ap.PlanStatus.CONVERGED, r.message
    states = integrate_controls(r, dynamics)
    assert np.linalg.norm(states[-1] - goal) <= 2 * r.settings['tolerance']



def _oscillator(x, u):
    return [40.0 * x[1], -40.0 * x[0] + u[0]]


def _kinked(x, u):
    return [np.sqrt(1 + x[1] ** 2) * np.cos(x[0]) + np.exp(-x[0] ** 2) * u[0],
            abs(x[0]) - min(x[0], x[1]) + max(0.0, x[1]) + u[0]]


OSCILLATOR = {'system': {'name': 'osc', 'states': ['x', 'y'], 'controls': ['u'],
                         'parameters': {'W': 40}, 'drift': ['W*y', '-W*x'],
                         'inputs': [['0'], ['1']]},
              'start': [1, 0], 'goal': [0.5, 0], 'terminal_time': 1}
KINKED = {'system': {'name': 'kinked', 'states': ['x', 'y'], 'controls': ['u'],
                     'drift': ['sqrt(1 + y**2)*cos(x)', 'abs(x) - min(x, y) + max(0, y)'],
                     'inputs': [['exp(-x**2)'], ['1']]},
          'start': [0, 0], 'goal': [0.5, 0.5], 'terminal_time': 2}


@pytest.mark.parametrize('mapping, solver, dynamics', [
    (OSCILLATOR, {'grid_points': 3}, _oscillator),
    (OSCILLATOR, {'grid_points': 4}, _oscillator),
    (KINKED, {'tolerance': 1e-8}, _kinked),
], ids=['oscillator on 3 points', 'oscillator on 4 points', 'kinked drift at 1e-8'])
def test_a_converged_plan_meets_the_tolerance_on_the_true_dynamics(mapping, solver, dynamics):
    # a path whose RK4 is not resolved at the most substeps gets a finer grid, or the plan
    # says it missed: CONVERGED means the true dynamics meet the tolerance
    r = ap.plan({**mapping, 'solver': solver})
    if r.success:
        end = integrate_controls(r, dynamics)[-1]
        assert np.max(np.abs(end - mapping['goal'])) <= solver.get('tolerance', 1e-3), r.message
    else:
        assert r.status is ap.PlanStatus.ENDPOINT_MISSED, r.message


@pytest.mark.parametrize('mapping', [
    {'system': 'unicycle', 'start': [0, 0, 0], 'goal': [0, 1, 1e308], 'terminal_time': 2},
    {'system': 'double_integrator', 'start': [0, 0], 'goal': [1, 0], 'terminal_time': 5e-324},
    {'system': {'name': 'cube_root', 'states': ['x', 'y'], 'controls': ['u'],
                'drift': ['y**(1/3)', '0'], 'inputs': [['0'], ['1']]},
     'start': [0, -0.5], 'goal': [0.5, 0.5], 'terminal_time': 2},
], ids=['goal near the double range', 'the smallest terminal time', 'NaN on the line'])
def test_an_initial_curve_whose_action_is_not_finite_is_diverged_at_once(mapping):
    # before, scipy's flow stepped on with a NaN action until the time limit (none: for ever)
    r = ap.plan(mapping, timeout=60.0)
    assert r.status is ap.PlanStatus.DIVERGED, r.message
    assert 'not finite on the initial curve' in r.message
