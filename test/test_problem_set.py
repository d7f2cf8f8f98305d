"""The problem set with default settings: every plan meets the tolerance and lands within 1 % of
its direct-collocation reference.

The problems (test/data/problems/*.yaml) are of the kinds robotics engineers pose; the references
(references.json) were computed once by CasADi + IPOPT collocation (bench/make_references.py),
independently of the planner. The endpoint is checked a second time here by integrating the
returned controls with scipy's solve_ivp through the system's own expressions.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from system_zoo import integrate_returned_controls

import aghf_planner as ap

PROBLEMS = Path(__file__).parent / 'data' / 'problems'
FILES = sorted(PROBLEMS.glob('*.yaml'))
REFERENCES = json.loads((PROBLEMS / 'references.json').read_text())['problems']
E_RTOL = 0.01


def test_the_problem_set_has_a_reference_for_every_problem():
    assert FILES and {f.stem for f in FILES} <= set(REFERENCES)


@pytest.mark.parametrize('path', FILES, ids=[f.stem for f in FILES])
def test_default_settings_meet_the_tolerance_and_the_reference(path):
    problem = ap.load_problem(path)
    ref = REFERENCES[path.stem]['reference']
    r = ap.plan(problem, timeout=60)
    assert r.success and r.status is ap.PlanStatus.CONVERGED, r.message
    tol = r.settings['tolerance']
    assert r.endpoint_error <= tol
    assert r.energy == pytest.approx(ref['energy'], rel=E_RTOL)
    if problem.free_terminal_time:
        assert r.terminal_time == pytest.approx(ref['terminal_time'], rel=E_RTOL)
    held = ~np.array(problem.goal_free)
    end = integrate_returned_controls(problem, r)
    assert np.max(np.abs(end - problem.goal)[held]) <= 2 * tol
    start_held = ~np.array(problem.start_free)
    assert np.allclose(r.states[0][start_held], np.array(problem.start)[start_held])


@pytest.mark.parametrize('path', FILES[:: max(1, len(FILES) // 6)],
                         ids=[f.stem for f in FILES[:: max(1, len(FILES) // 6)]])
def test_the_coarse_to_fine_path_gives_the_same_plan_as_the_flow_alone(path):
    problem = ap.load_problem(path)
    fast, flow = (ap.plan(problem, coarse_grid_points=c, timeout=60) for c in (13, 0))
    assert fast.success and flow.success, (fast.message, flow.message)
    assert fast.terminal_time == pytest.approx(flow.terminal_time, rel=1e-6)
    assert fast.energy == pytest.approx(flow.energy, rel=1e-6)
