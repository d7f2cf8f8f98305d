"""The on-disk model cache: a second process plans a known system without sympy; a damaged, stale
or concurrently written cache never breaks a plan; a folder others could write is not used."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from system_zoo import DENSE_COLUMN_3

import aghf_planner as ap
from aghf_planner import model_cache
from aghf_planner.model import flow_model
from aghf_planner.systems import _cached_inputs, compiled_inputs

ROOT = Path(__file__).resolve().parents[1]

# A system with its own complement and a state-dependent F (one state per entry: F_bar is still
# inverted in closed form), a system that is never asked for its compiled F to choose a
# complement; and one whose dense input column takes the numeric inverse of F_bar.
CUSTOM = {
    'system': {'name': 'shear', 'states': ['x', 'y'], 'controls': ['u'],
               'drift': [0, '0.5*x'], 'inputs': [[1], ['1 + x**2/4']],
               'complement': [[0], [1]]},
    'start': [0, 0], 'goal': [1, 0.2], 'terminal_time': 1.0,
    'solver': {'grid_points': 30},
}
PROBLEMS = {
    'parallel_parking': 'parallel_parking',
    'double_integrator_free_velocity': 'double_integrator_free_velocity',
    'custom_complement': CUSTOM,
    'dense_column': {'system': DENSE_COLUMN_3[0], 'start': [0, 0, 0], 'goal': [1, 0.5, 0],
                     'terminal_time': 2.0, 'solver': {'grid_points': 30}},
}

PLAN_SCRIPT = textwrap.dedent("""
    import json, sys
    import aghf_planner as ap
    r = ap.plan(json.loads(sys.argv[1]))
    print(json.dumps({'sympy': 'sympy' in sys.modules,
                      'scipy_linalg': 'scipy.linalg' in sys.modules,
                      'source': r.stats.get('model_source'),
                      'T': r.terminal_time, 'E': r.energy, 'success': r.success,
                      'message': r.message}))
""")


def plan_in_new_process(problem, folder: Path | str) -> dict:
    """Plan ``problem`` in a fresh interpreter whose model cache is ``folder``."""
    env = dict(os.environ, AGHF_MODEL_CACHE=str(folder))
    out = subprocess.run([sys.executable, '-c', PLAN_SCRIPT, json.dumps(problem)], env=env,
                         capture_output=True, text=True, cwd=ROOT, timeout=300, check=True)
    return json.loads(out.stdout.splitlines()[-1])


def clear_memory_caches():
    """Forget the models and compiled inputs held in this process (the disk cache stays)."""
    flow_model.cache_clear()
    compiled_inputs.cache_clear()
    _cached_inputs.cache_clear()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty model cache folder of this test alone (0700)."""
    folder = tmp_path / 'cache'
    monkeypatch.setenv(model_cache.ENV, str(folder))
    clear_memory_caches()
    yield folder
    clear_memory_caches()


@pytest.mark.parametrize('name', sorted(PROBLEMS))
def test_second_process_plans_a_cached_system_without_sympy(cache, name):
    first = plan_in_new_process(PROBLEMS[name], cache)
    second = plan_in_new_process(PROBLEMS[name], cache)
    assert first['sympy'] and first['source'] == 'derived'
    assert not second['sympy'], 'a cached system imported sympy'
    assert second['source'] == 'disk'
    assert (second['T'], second['E'], second['success']) == (
        first['T'], first['E'], first['success'])


def test_cache_folder_is_created_private(cache):
    r = ap.plan('parallel_parking', grid_points=20)
    assert r.stats['model_source'] == 'derived'
    assert (cache.stat().st_mode & 0o777) == 0o700
    files = sorted(cache.iterdir())
    assert {f.name.split('-')[0] for f in files} == {'model', 'system'}
    assert all((f.stat().st_mode & 0o077) == 0 for f in files)


def _damage_truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _damage_garbage(path: Path) -> None:
    path.write_bytes(b'\x00\xff not json at all \xfe')


def _damage_stale(path: Path) -> None:
    entry = json.loads(path.read_text())
    entry['version'] = '0' * 64  # written by another version of the code
    path.write_text(json.dumps(entry))


def _damage_code(path: Path) -> None:
    text = path.read_text().replace('def _lambdifygenerated(', 'def _lambdifygenerated((')
    path.write_text(text)


def _damage_wrong_names(path: Path) -> None:
    entry = json.loads(path.read_text())

    def walk(node):
        if isinstance(node, dict):
            if 'globals' in node and isinstance(node['globals'], dict):
                node['globals'] = {k: 'os:system' for k in node['globals']}
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)
    walk(entry)
    path.write_text(json.dumps(entry))


def _damage_other_key(path: Path) -> None:
    entry = json.loads(path.read_text())
    entry['key'] = 'f' * 64  # an entry of another system under this name
    path.write_text(json.dumps(entry))


DAMAGES = [_damage_truncate, _damage_garbage, _damage_stale, _damage_code, _damage_wrong_names,
           _damage_other_key]


@pytest.mark.parametrize('damage', DAMAGES, ids=lambda f: f.__name__.removeprefix('_damage_'))
def test_damaged_or_stale_entries_are_rebuilt(cache, damage):
    reference = ap.plan('parallel_parking', grid_points=20)
    for path in cache.iterdir():
        damage(path)
    clear_memory_caches()
    rebuilt = ap.plan('parallel_parking', grid_points=20)
    assert rebuilt.success and rebuilt.stats['model_source'] == 'derived'
    assert (rebuilt.terminal_time, rebuilt.energy) == (reference.terminal_time, reference.energy)
    clear_memory_caches()
    again = ap.plan('parallel_parking', grid_points=20)
    assert again.stats['model_source'] == 'disk', 'the damaged entry was not rewritten'
    assert (again.terminal_time, again.energy) == (reference.terminal_time, reference.energy)


def test_damaged_system_entry_means_the_definition_is_parsed_again(cache):
    ap.plan('parallel_parking', grid_points=20)
    for path in cache.glob('system-*.json'):
        _damage_truncate(path)
    second = plan_in_new_process('parallel_parking', cache)
    assert second['success'] and second['sympy']  # parsed (and checked) again
    third = plan_in_new_process('parallel_parking', cache)
    assert not third['sympy'] and third['source'] == 'disk'


WRITER_SCRIPT = textwrap.dedent("""
    import sys
    from aghf_planner import model_cache
    payload = {'text': sys.argv[1] * 200_000}
    for _ in range(int(sys.argv[2])):
        assert model_cache.store('race', 'one key', payload)
""")

READER_SCRIPT = textwrap.dedent("""
    import json, sys, time
    from aghf_planner import model_cache
    seen = {'none': 0, 'whole': 0, 'torn': 0}
    start = time.monotonic()
    while time.monotonic() < start + float(sys.argv[1]) or (
            not seen['whole'] and time.monotonic() < start + 60):
        data = model_cache.load('race', 'one key')
        if data is None:
            seen['none'] += 1
        elif len(data['text']) == 200_000 and len(set(data['text'])) == 1:
            seen['whole'] += 1
        else:
            seen['torn'] += 1
    print(json.dumps(seen))
""")


def test_writers_racing_on_one_entry_leave_it_whole(cache):
    env = dict(os.environ, AGHF_MODEL_CACHE=str(cache))
    writers = [subprocess.Popen([sys.executable, '-c', WRITER_SCRIPT, letter, '40'], env=env,
                                cwd=ROOT) for letter in 'abc']
    reader = subprocess.run([sys.executable, '-c', READER_SCRIPT, '3'], env=env, cwd=ROOT,
                            capture_output=True, text=True, timeout=120, check=True)
    assert [w.wait(timeout=120) for w in writers] == [0, 0, 0]
    seen = json.loads(reader.stdout)
    assert seen['torn'] == 0 and seen['whole'] > 0
    data = model_cache.load('race', 'one key')
    assert len(data['text']) == 200_000 and data['text'][0] in 'abc'
    assert not list(cache.glob('.tmp-*')), 'a temporary file was left behind'


def test_processes_deriving_at_once_leave_a_valid_cache(cache):
    env = dict(os.environ, AGHF_MODEL_CACHE=str(cache))
    procs = [subprocess.Popen([sys.executable, '-c', PLAN_SCRIPT, json.dumps(CUSTOM)], env=env,
                              cwd=ROOT, stdout=subprocess.PIPE, text=True) for _ in range(3)]
    results = [json.loads(p.communicate(timeout=300)[0].splitlines()[-1]) for p in procs]
    assert any(r['source'] == 'derived' for r in results)
    after = plan_in_new_process(CUSTOM, cache)
    assert not after['sympy'] and after['source'] == 'disk'
    assert {(r['T'], r['E']) for r in results} == {(after['T'], after['E'])}


def _group_writable(folder: Path) -> None:
    folder.mkdir(mode=0o700)
    folder.chmod(0o770)


def _world_writable(folder: Path) -> None:
    folder.mkdir(mode=0o700)
    folder.chmod(0o777)


def _a_link(folder: Path) -> None:
    target = folder.parent / 'elsewhere'
    target.mkdir(mode=0o700)
    folder.symlink_to(target)


def _owned_by_another(folder: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip('needs root to give a folder to another user')
    folder.mkdir(mode=0o700)
    os.chown(folder, 4242, 4242)


def _a_file(folder: Path) -> None:
    folder.write_text('not a folder')


@pytest.mark.parametrize('make', [_group_writable, _world_writable, _a_link, _owned_by_another,
                                  _a_file], ids=lambda f: f.__name__.strip('_'))
def test_unsafe_cache_folder_is_not_used(tmp_path, monkeypatch, make, caplog):
    folder = tmp_path / 'cache'
    make(folder)
    monkeypatch.setenv(model_cache.ENV, str(folder))
    clear_memory_caches()
    assert model_cache.cache_dir() is None
    r = ap.plan('parallel_parking', grid_points=20)
    assert r.success and r.stats['model_source'] == 'derived'
    if folder.is_dir():
        assert not list(folder.resolve().iterdir()), 'an entry was written into an unsafe folder'
    clear_memory_caches()


@pytest.mark.parametrize('mode', [0o666, 0o620])
def test_entry_writable_by_others_is_not_loaded(cache, mode):
    ap.plan('parallel_parking', grid_points=20)
    for path in cache.iterdir():
        path.chmod(mode)
    clear_memory_caches()
    r = ap.plan('parallel_parking', grid_points=20)
    assert r.success and r.stats['model_source'] == 'derived'


def test_entry_that_is_a_link_is_not_loaded(cache, tmp_path):
    ap.plan('parallel_parking', grid_points=20)
    for path in cache.glob('model-*.json'):
        target = tmp_path / path.name
        path.rename(target)
        path.symlink_to(target)
    clear_memory_caches()
    r = ap.plan('parallel_parking', grid_points=20)
    assert r.success and r.stats['model_source'] == 'derived'


@pytest.mark.parametrize('setting', ['off', 'OFF', '0', 'relative/folder'])
def test_cache_can_be_turned_off(tmp_path, monkeypatch, setting):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(model_cache.ENV, setting)
    clear_memory_caches()
    r = ap.plan('parallel_parking', grid_points=20)
    assert r.success and r.stats['model_source'] == 'derived'
    assert not list(tmp_path.iterdir())
    clear_memory_caches()


def test_default_folder_follows_xdg_cache_home(tmp_path, monkeypatch):
    monkeypatch.delenv(model_cache.ENV, raising=False)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path))
    assert model_cache.cache_dir() == tmp_path / 'aghf_planner'
    assert (tmp_path / 'aghf_planner').stat().st_mode & 0o777 == 0o700


def test_plans_in_one_process_share_the_model(cache):
    first = ap.plan('parallel_parking', grid_points=20)
    second = ap.plan('parallel_parking', grid_points=30)
    assert (first.stats['model_source'], second.stats['model_source']) == ('derived', 'memory')


def test_function_bound_to_an_unknown_object_is_not_cached():
    namespace = {'helper': len}
    exec('def f(x):\n    return helper(x)\n', namespace)  # no source in linecache
    with pytest.raises(model_cache.UncacheableError):
        model_cache.function_record(namespace['f'])


@pytest.mark.parametrize('setting', ['off', 'cache'])
def test_solver_process_answers_its_first_request_without_deriving(tmp_path, monkeypatch,
                                                                   setting):
    from aghf_planner.solver_process import SolverProcess

    monkeypatch.setenv(model_cache.ENV, 'off' if setting == 'off' else str(tmp_path / 'c'))
    solver = SolverProcess()
    try:
        first = solver.plan(ap.load_problem('parallel_parking'), timeout=120.0)
        other = solver.plan(ap.load_problem('double_integrator_free_velocity'), timeout=120.0)
    finally:
        solver.close()
    assert first.success and other.success
    # The warm-up had both models ready before the solver process said it was ready.
    assert (first.stats['model_source'], other.stats['model_source']) == ('memory', 'memory')


@pytest.mark.parametrize('data', [{'x': float('nan')}, {'x': object()}])
def test_data_that_is_not_json_is_not_stored(cache, data):
    assert model_cache.store('odd', 'key', data) is False
    assert model_cache.load('odd', 'key') is None


def test_the_folder_stays_bounded_and_dead_writers_leave_nothing_for_long(cache, monkeypatch):
    monkeypatch.setattr(model_cache, 'MAX_ENTRIES', 2)
    for i in range(3):
        assert model_cache.store('probe', f'key {i}', {'i': i})
        path = next(p for p in cache.glob('probe-*.json') if json.loads(p.read_text())[
            'data'] == {'i': i})
        os.utime(path, (1000.0 + i, 1000.0 + i))  # the first is the oldest
    stale, fresh = cache / '.tmp-dead.so', cache / '.tmp-writing.json'
    stale.write_bytes(b'half a kernel')
    fresh.write_text('{')
    old = os.stat(stale).st_mtime - 2 * model_cache.STALE_TEMPORARY_SECONDS
    os.utime(stale, (old, old))
    assert model_cache.store('probe', 'key 3', {'i': 3})
    kept = sorted(json.loads(p.read_text())['data']['i'] for p in cache.glob('probe-*.json'))
    assert kept == [2, 3]
    assert not stale.exists() and fresh.exists()
    assert model_cache.load('probe', 'key 0') is None and model_cache.load('probe', 'key 3') == {
        'i': 3}
