"""The compiled kernels: the same action, derivatives, Newton solve and paths as the numpy path,
the same plans, and a kernel file that is damaged, writable by others or cannot be built never
breaks a plan (the numpy path runs, or the kernel is built again)."""

import os
import stat
from dataclasses import replace

import numpy as np
import pytest
import sympy
from test_flow import CASES, discretization
from test_model_cache import clear_memory_caches, plan_in_new_process

import aghf_planner as ap
from aghf_planner import kernels, model_cache
from aghf_planner.extraction import PathDiverged, drive, integrate_path
from aghf_planner.flow import Discretization
from aghf_planner.model import flow_model
from aghf_planner.systems import complement_columns, get_system

needs_cc = pytest.mark.skipif(kernels.compiler() is None, reason='no C compiler (cc) here')


@pytest.fixture
def fresh_kernels(monkeypatch):
    """No kernel loaded in this process yet (they are restored after the test)."""
    monkeypatch.setattr(kernels, '_LOADED', {})


@pytest.fixture
def own_cache(tmp_path, monkeypatch, fresh_kernels):
    """A model cache (and so kernel) folder of this test alone."""
    folder = tmp_path / 'cache'
    monkeypatch.setenv(model_cache.ENV, str(folder))
    clear_memory_caches()
    yield folder
    clear_memory_caches()


def without_kernel(disc):
    numpy_disc = disc.copy()
    numpy_disc.kernel = None
    return numpy_disc


@needs_cc
@pytest.mark.parametrize('name,ftt', CASES)
def test_the_kernel_gives_the_numpy_action_gradient_and_hessian(name, ftt):
    disc, X = discretization(name, ftt, N=9)
    assert disc.kernel is not None, 'a closed-form model has a kernel (a C compiler is here)'
    rng = np.random.default_rng(1)
    disc.shift = rng.standard_normal(disc.shift.shape) * 0.1  # multipliers in play
    disc.d[: disc.model.n_penalised] = 300.0
    ref = without_kernel(disc)
    assert disc.action(X) == pytest.approx(ref.action(X), rel=1e-13)
    np.testing.assert_allclose(disc.gradient(X), ref.gradient(X), rtol=1e-12, atol=1e-12)
    (g, blocks), (g_ref, blocks_ref) = (d.gradient(X, with_hessian=True) for d in (disc, ref))
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(blocks, blocks_ref, rtol=1e-12, atol=1e-10)


@needs_cc
@pytest.mark.parametrize('name,ftt', CASES)
@pytest.mark.parametrize('shift_scale', [1e4, 1.0, -1e4])  # definite, mild, indefinite
def test_the_kernel_solves_the_damped_newton_system_as_lapack(name, ftt, shift_scale):
    disc, X = discretization(name, ftt, N=9)
    rng = np.random.default_rng(3)
    _, blocks = disc.gradient(X, with_hessian=True)
    shift = shift_scale * rng.uniform(0.5, 2.0, X.size)
    g = rng.standard_normal(X.size) * disc.free
    x = disc.solve(blocks, shift, g)
    np.testing.assert_allclose(x, without_kernel(disc).solve(blocks, shift, g), rtol=1e-9,
                               atol=1e-12 * np.max(np.abs(x)))
    # and it solves the system: H on the free entries, identity on the held ones
    H = disc.sparse(blocks).toarray()
    keep = np.outer(disc.free, disc.free)
    A = H * keep + np.diag(np.where(disc.free, shift, 1.0))
    np.testing.assert_allclose(A @ x, g, atol=1e-9 * np.max(np.abs(A)) * np.max(np.abs(x)))


@needs_cc
@pytest.mark.parametrize('name,ftt', CASES)
@pytest.mark.parametrize('substeps', [1, 3])
def test_the_kernel_path_is_the_python_rk4(name, ftt, substeps):
    disc, X = discretization(name, ftt, N=20)
    model, system = disc.model, disc.model.system
    rng = np.random.default_rng(2)
    time = np.cumsum(np.r_[0.0, rng.uniform(0.02, 0.1, 19)])
    x0 = rng.standard_normal(system.n) * 0.3
    for slip, dynamics, width in ((False, model.dynamics, system.m),
                                  (True, model.slip_dynamics, system.n)):
        inputs = rng.standard_normal((20, width))
        np.testing.assert_allclose(drive(model, x0, time, inputs, substeps, slip),
                                   integrate_path(dynamics, x0, time, inputs, substeps),
                                   rtol=1e-13, atol=1e-13)


def two_states(drift: str) -> dict:
    """x' = drift(x, y) + u, y' = 0: a system to take out of its domain."""
    return {'name': 'domain', 'states': ['x', 'y'], 'controls': ['u'], 'drift': [drift, 0],
            'inputs': [[1], [0]]}


def model_of(definition: dict):
    system = get_system(definition)
    return flow_model(system, False, complement_columns(system, np.ones((1, 2))))


@needs_cc
@pytest.mark.parametrize('drift,control', [
    ('log(x) + exp(x)', -40.0),  # log of a negative
    ('log(x) + exp(x)', 1e3),  # overflow
    ('x**(1/3) + 1', -40.0),  # a negative base to a fractional power (complex in Python)
    ('min(sqrt(x), 2)', -40.0),  # a NaN that fmin would drop
])
def test_a_path_that_leaves_the_domain_is_diverged_at_the_same_time(drift, control):
    model = model_of(two_states(drift))
    assert model.kernel is not None
    time, inputs, x0 = np.linspace(0, 1, 11), np.full((11, 1), control), np.array([0.5, 0.0])
    with pytest.raises(PathDiverged) as compiled:
        drive(model, x0, time, inputs)
    with pytest.raises(PathDiverged) as python:
        integrate_path(model.dynamics, x0, time, inputs)
    assert compiled.value.time == python.value.time


@needs_cc
@pytest.mark.parametrize('drift', ['min(sqrt(x), 1) * y', 'x**(1/3) * y', 'abs(x) * sqrt(x) * y',
                                   '100000000000000000000*y + x'])
def test_the_kernel_gives_numpy_values_outside_the_domain_and_for_huge_constants(drift):
    model = model_of(two_states(drift))
    assert model.kernel is not None
    grid = np.linspace(0, 1, 6)
    disc = Discretization(model, grid, np.zeros((6, 2), bool), 100.0)
    X = np.column_stack([np.linspace(-1, 1, 6), np.linspace(0.2, 0.7, 6)])  # x < 0 at first
    ref = without_kernel(disc)
    with np.errstate(all='ignore'):
        pairs = [(disc.action(X), ref.action(X)), (disc.gradient(X), ref.gradient(X)),
                 *zip(disc.gradient(X, with_hessian=True), ref.gradient(X, with_hessian=True))]
    for ours, theirs in pairs:
        ours, theirs = np.asarray(ours), np.asarray(theirs)
        np.testing.assert_array_equal(np.isfinite(ours), np.isfinite(theirs))
        finite = np.isfinite(theirs)
        np.testing.assert_allclose(ours[finite], theirs[finite], rtol=1e-12)


@needs_cc
def test_a_plan_is_the_same_without_kernels(monkeypatch, fresh_kernels):
    problem = ap.load_problem('parallel_parking')
    compiled = ap.plan(problem)
    monkeypatch.setenv(kernels.ENV, 'off')
    assert flow_model.cache_info().currsize and not kernels.enabled()
    plain = ap.plan(problem)
    assert compiled.success and plain.success
    assert compiled.terminal_time == pytest.approx(plain.terminal_time, rel=1e-9)
    assert compiled.energy == pytest.approx(plain.energy, rel=1e-9)
    np.testing.assert_allclose(compiled.states, plain.states, atol=1e-8)


def kernel_files(folder):
    return sorted(folder.glob('kernel-*.so'))


def parking_model():
    system = get_system('unicycle')
    return flow_model(system, True, complement_columns(system, np.zeros(system.n)))


def _garbage(path):
    path.write_bytes(b'not a shared object')


def _truncated(path):
    path.write_bytes(path.read_bytes()[:1000])


def _writable_by_others(path):
    path.chmod(0o666)


@needs_cc
@pytest.mark.parametrize('damage', [_garbage, _truncated, _writable_by_others])
def test_a_damaged_or_unsafe_kernel_file_is_built_again(own_cache, damage):
    # Built by another process: a shared object damaged in place under a process that has it
    # loaded breaks that process (as any library would), so this one loads it only after.
    assert plan_in_new_process('parallel_parking', own_cache)['success']
    (path,) = kernel_files(own_cache)
    damage(path)
    model = parking_model()
    kernel = model.kernel
    assert kernel is not None
    assert not path.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH)
    disc, X = discretization('unicycle', True, N=9)
    assert kernel.action(X, disc.dt, disc.d, disc.shift) == pytest.approx(
        without_kernel(disc).action(X), rel=1e-13)


@pytest.mark.parametrize('setting', [{'CC': '/nonexistent/cc'}, {'CC': 'false'}, {'CC': '"cc'},
                                     {model_cache.ENV: 'off'}, {kernels.ENV: 'off'}])
def test_without_a_compiler_or_a_cache_the_numpy_path_plans(own_cache, monkeypatch, setting):
    for key, value in setting.items():
        monkeypatch.setenv(key, value)
    problem = replace(ap.load_problem('parallel_parking'))
    assert parking_model().kernel is None
    result = ap.plan(problem)
    assert result.success and result.terminal_time == pytest.approx(1.4072, abs=1e-3)
    assert not kernel_files(own_cache)


@needs_cc
def test_a_known_system_plans_without_sympy_or_scipy_linalg(own_cache):
    first = plan_in_new_process('parallel_parking', own_cache)
    second = plan_in_new_process('parallel_parking', own_cache)
    assert first['success'] and second['success'] and second['source'] == 'disk'
    assert not second['sympy'] and not second['scipy_linalg']  # the kernel solves Newton's
    assert second['T'] == pytest.approx(first['T'], rel=1e-12)


@needs_cc
def test_a_kernel_is_built_once_per_machine(own_cache):
    assert parking_model().kernel is not None
    (path,) = kernel_files(own_cache)
    built = path.stat().st_mtime_ns
    kernels._LOADED.clear()
    clear_memory_caches()
    assert parking_model().kernel is not None
    assert kernel_files(own_cache) == [path] and path.stat().st_mtime_ns == built
    assert stat.S_IMODE(path.stat().st_mode) == 0o700 and path.stat().st_uid == os.geteuid()
    assert not list(own_cache.glob('.tmp-*'))


def _unknown_function(x):
    return sympy.Function('system')(x[0])


def _stray_symbol(x):
    return x[0] + sympy.Symbol('exit')


@pytest.mark.parametrize('make', [_unknown_function, _stray_symbol])
def test_an_expression_without_a_c_form_gives_no_kernel(make):
    x = list(sympy.symbols('a b', real=True))
    z = x + list(sympy.symbols('va vb', real=True))
    w = [make(z), z[3]]
    zero = [sympy.S.Zero] * 4
    good = kernels.kernel_source([z[2], z[3]], zero * 2, zero * 8, z,
                                 (x, x[:1], [x[1], x[0]]), (x, x, [x[1], x[0]]))
    assert good is not None and 'z[2]' in good
    assert kernels.kernel_source(w, zero * 2, zero * 8, z, (x, x[:1], [x[1], x[0]]),
                                 (x, x, [x[1], x[0]])) is None
