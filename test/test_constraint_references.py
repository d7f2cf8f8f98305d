"""Obstacles and control bounds against direct collocation with the same constraints.

References: test/data/problems/references.json (CasADi + IPOPT, the discs as constraints at the
collocation points, the bounds on the control; bench/make_references.py). The clearance is
measured here from the returned controls, integrated by scipy's solve_ivp, against the discs'
own geometry.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import sympy
from scipy.integrate import solve_ivp

import aghf_planner as ap

PROBLEMS = Path(__file__).parent / 'data' / 'problems'
FILES = sorted((PROBLEMS / 'obstacles').glob('*.yaml'))
REFERENCES = json.loads((PROBLEMS / 'references.json').read_text())['problems']
E_RTOL = 0.02


def _reference(path: Path) -> dict:
    return REFERENCES[f'obstacles/{path.stem}'] if f'obstacles/{path.stem}' in REFERENCES \
        else REFERENCES[path.stem]


def _dense_path(problem: ap.Problem, result: ap.PlanResult) -> np.ndarray:
    """The states along the returned controls, about every 1 ms and at the end, by solve_ivp."""
    system = problem.system
    u = sympy.symbols(f'u0:{system.m}', real=True)
    f = sympy.lambdify([system.symbols, u], list(
        sympy.Matrix(system.drift) + sympy.Matrix(system.inputs) * sympy.Matrix(u)), 'numpy')

    def rhs(t, x):
        return np.array(f(x, [np.interp(t, result.time, c) for c in result.controls.T]),
                        dtype=float)

    t = np.linspace(result.time[0], result.time[-1], int(1e3 * (result.time[-1] - result.time[0])))
    sol = solve_ivp(rhs, (result.time[0], result.time[-1]), result.states[0], t_eval=t,
                    rtol=1e-10, atol=1e-12, max_step=float(np.min(np.diff(result.time))))
    return sol.y.T


@pytest.mark.parametrize('path', FILES, ids=[f.stem for f in FILES])
def test_constrained_plans_keep_their_constraints_within_2_percent_of_collocation(path):
    problem = ap.load_problem(path)
    ref = _reference(path)
    r = ap.plan(problem, timeout=60)
    assert r.success, r.message
    assert r.energy == pytest.approx(ref['reference']['energy'], rel=E_RTOL)
    states = _dense_path(problem, r)
    held = ~np.array(problem.goal_free)
    assert np.max(np.abs(states[-1] - problem.goal)[held]) <= 2 * r.settings['tolerance']
    pose = problem.system.pose_map()
    for ob in ref['obstacles']:
        ix, iy = (problem.system.states.index(pose[k]) for k in ('x', 'y'))
        distance = np.hypot(states[:, ix] - ob['center'][0], states[:, iy] - ob['center'][1])
        assert np.min(distance) >= ob['radius'] + ob['margin'] - 1e-3  # the margin is kept
    if ref['control_bounds'] is not None:
        lo, hi = np.array(ref['control_bounds']).T
        assert np.all(r.controls >= lo - 1e-12) and np.all(r.controls <= hi + 1e-12)
        assert r.stats['bounds_hold']
