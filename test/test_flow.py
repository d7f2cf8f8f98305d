"""The discretisation's derivatives against finite differences, and flow invariants."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import RK45

from aghf_planner import plan
from aghf_planner.flow import BandedLU, Discretization, install_banded_lu
from aghf_planner.model import flow_model
from aghf_planner.settings import FlowForm
from aghf_planner.systems import complement_columns, get_system


def discretization(name, ftt, N=12, penalty=50.0, seed=0):
    system = get_system(name)
    model = flow_model(system, ftt, complement_columns(system, np.zeros(system.n)))
    grid = np.linspace(0, 1, N)
    fixed = np.zeros((N, model.n), bool)
    fixed[0, : system.n] = True
    fixed[-1, 0] = True
    disc = Discretization(model, grid, fixed, penalty)
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((N, model.n)) * 0.3
    if ftt:
        X[:, model.scale_index] += 1.0
    return disc, X


CASES = [('unicycle', True), ('unicycle', False), ('kinematic_car', False),
         ('dynamic_unicycle', True), ('double_integrator', False)]


@pytest.mark.parametrize('name,ftt', CASES)
def test_gradient_matches_finite_differences(name, ftt):
    disc, X = discretization(name, ftt)
    g = disc.gradient(X).ravel()
    eps = 1e-6
    fd = np.empty(X.size)
    for i in range(X.size):
        E = np.zeros(X.size)
        E[i] = eps
        fd[i] = (disc.action(X + E.reshape(X.shape)) - disc.action(X - E.reshape(X.shape))) / (
            2 * eps)
    assert np.allclose(g, fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(fd)))


@pytest.mark.parametrize('name,ftt', CASES)
def test_hessian_matches_finite_differences(name, ftt):
    disc, X = discretization(name, ftt)
    _, blocks = disc.gradient(X, with_hessian=True)
    H = disc.sparse(blocks).toarray()
    eps = 1e-6
    fd = np.empty_like(H)
    for j in range(X.size):
        E = np.zeros(X.size)
        E[j] = eps
        fd[:, j] = (disc.gradient(X + E.reshape(X.shape)).ravel()
                    - disc.gradient(X - E.reshape(X.shape)).ravel()) / (2 * eps)
    assert np.allclose(H, fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)))
    assert np.allclose(H, H.T, atol=1e-9 * np.max(np.abs(H)))


@pytest.mark.parametrize('factor, damping, definite', [
    ('factor_banded', 3.0, None), ('factor_symmetric', 1e4, True),
    ('factor_symmetric', -1e4, False)])
def test_banded_solve_matches_dense(factor, damping, definite):
    disc, X = discretization('unicycle', True)
    _, blocks = disc.gradient(X, with_hessian=True)
    shift = np.repeat(disc.mass, disc.n) * damping
    ab = disc.banded(blocks, shift)
    H = disc.sparse(blocks).toarray() + np.diag(shift)
    free = disc.free
    K = H.copy()
    K[~free, :] = 0
    K[:, ~free] = 0
    K[~free, ~free] = 1
    b = np.random.default_rng(1).standard_normal(X.size) * free
    lu = BandedLU(disc.bandwidth)
    factors = getattr(lu, factor)(ab)
    if definite is not None:  # the symmetric factorisation is Cholesky's (no pivots) exactly
        assert bool(np.all(np.linalg.eigvalsh(K) > 0)) is definite  # when K is definite
        assert (factors[1] is None) is definite
    assert np.allclose(lu.solve(factors, b), np.linalg.solve(K, b))


@pytest.mark.parametrize('form', list(FlowForm))
def test_flow_direction_decreases_the_action(form):
    disc, X = discretization('unicycle', True)
    g = disc.gradient(X)
    R = disc.row_scaling(X, form)
    f = -np.matmul(R, g[:, :, None])[:, :, 0]
    assert np.all(f[disc.fixed] == 0)
    assert np.sum(g * f) < 0


DENSE = {'states': ['p', 'q', 'r', 's'], 'controls': ['u'],
         'drift': ['sin(q)', 'cos(r)*p', 's*p', 'sin(p*q)'],
         'inputs': [['1 + sin(p)/10'], ['cos(q)'], ['1/2'], ['1 + r**2']]}


@pytest.mark.parametrize('spec,ftt', [('unicycle', True), ('kinematic_car', False),
                                      (DENSE, True), (DENSE, False)])
def test_numeric_inverse_matches_the_closed_form(spec, ftt):
    # F_bar^{-1} is applied numerically where a symbolic inverse would grow too large; both
    # paths must give the same w and derivatives.
    system = get_system(spec)
    model = flow_model(system, ftt, complement_columns(system, np.zeros(system.n)))
    assert model.closed_form is not None
    numeric = replace(model, closed_form=None)
    rng = np.random.default_rng(3)
    x = rng.standard_normal((7, model.n)) * 0.4
    if ftt:
        x[:, model.scale_index] += 1.0
    v = rng.standard_normal((7, model.n))
    for a, b in zip(model.residual_derivatives(x, v, 2), numeric.residual_derivatives(x, v, 2)):
        assert np.allclose(a, b, rtol=1e-9, atol=1e-9)
    assert np.allclose(model.residual(x, v), numeric.residual(x, v))


@pytest.mark.parametrize('spec,ftt', [('unicycle', True), ('kinematic_car', False),
                                      (DENSE, True)])
def test_the_cheap_condition_bound_is_never_below_the_true_condition_number(spec, ftt):
    system = get_system(spec)
    model = flow_model(system, ftt, complement_columns(system, np.zeros(system.n)))
    x = np.random.default_rng(4).standard_normal((40, model.n)) * 0.4
    if ftt:
        x[:, model.scale_index] += 1.0
    cond = np.linalg.cond(model.fbar(*x.T))
    # it passes a curve only when every point is conditioned better than the limit, so the
    # limit between the largest condition number and the bound decides as the SVD would
    assert model.conditioned(*x.T, limit=10 * cond.max() * model.n)
    assert not model.conditioned(*x.T, limit=cond.max())
    if ftt:  # a time scale a = 0 makes F_bar singular: the bound never passes it
        x[5, model.scale_index] = 0.0
        assert not model.conditioned(*x.T, limit=1e10)


def test_scipys_bdf_factors_with_the_banded_lu():
    r = plan('parallel_parking', coarse_grid_points=0)
    assert r.success, r.message
    assert r.stats['steps'] > 0 and r.stats['banded_factorisations'] > 0


def test_a_bdf_without_the_lu_hook_keeps_its_own_lu():
    solver = RK45(lambda t, y: -y, 0.0, np.ones(2), 1.0)
    assert install_banded_lu(solver, BandedLU(1)) is False
