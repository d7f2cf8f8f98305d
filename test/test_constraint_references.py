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
from system_zoo import integrate_returned_controls

import aghf_planner as ap

PROBLEMS = Path(__file__).parent / 'data' / 'problems'
FILES = sorted((PROBLEMS / 'obstacles').glob('*.yaml'))
REFERENCES = json.loads((PROBLEMS / 'references.json').read_text())['problems']
E_RTOL = 0.02


def _reference(path: Path) -> dict:
    return REFERENCES[f'obstacles/{path.stem}'] if f'obstacles/{path.stem}' in REFERENCES \
        else REFERENCES[path.stem]


@pytest.mark.parametrize('path', FILES, ids=[f.stem for f in FILES])
def test_constrained_plans_keep_their_constraints_within_2_percent_of_collocation(path):
    problem = ap.load_problem(path)
    ref = _reference(path)
    r = ap.plan(problem, timeout=60)
    assert r.success, r.message
    assert r.energy == pytest.approx(ref['reference']['energy'], rel=E_RTOL)
    states = integrate_returned_controls(problem, r, np.linspace(
        r.time[0], r.time[-1], int(1e3 * (r.time[-1] - r.time[0]))))  # every ms, and the end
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
