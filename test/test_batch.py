"""Batches: plan_many on local processes, on any executor and on a Dask cluster gives what plan()
gives, in input order, every failure included; aghf-plan --batch writes one line per problem."""

import io
import json
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import aghf_planner as ap
from aghf_planner.batch import in_order, read_batch

ROOT = Path(__file__).resolve().parents[1]

PROBLEMS = [
    'parallel_parking',
    {'name': 'di', 'system': 'double_integrator', 'start': [0, 0], 'goal': [1, 0],
     'terminal_time': 1, 'solver': {'grid_points': 40}},
    {'name': 'bad system', 'system': 'no_such_system', 'start': [0], 'goal': [1],
     'terminal_time': 1},
    'double_integrator_free_velocity',
    {'name': 'unsafe', 'system': {'states': ['x', 'y'], 'controls': ['u'],
                                  'drift': ['__import__("os")', 0], 'inputs': [[0], [1]]},
     'start': [0, 0], 'goal': [1, 0], 'terminal_time': 1},
    {'name': 'car', 'system': 'kinematic_car', 'start': [0, 0, 0, 0], 'goal': [1, 0.2, 0, 0],
     'terminal_time': 2, 'solver': {'grid_points': 40}},
]


@pytest.fixture(scope='module')
def references():
    """plan() of every problem, one after the other in this process."""
    return [ap.plan(p) for p in PROBLEMS]


def assert_same(results, references):
    assert len(results) == len(references)
    for got, want in zip(results, references):
        assert (got.status, got.message) == (want.status, want.message)
        if want.success:
            np.testing.assert_allclose(
                [got.terminal_time, got.energy], [want.terminal_time, want.energy], rtol=1e-9)
            np.testing.assert_allclose(got.states, want.states, rtol=1e-9, atol=1e-12)


def test_plan_many_on_local_processes_matches_plan(references):
    assert_same(ap.plan_many(PROBLEMS, workers=2), references)


@pytest.mark.parametrize('make', [lambda: ThreadPoolExecutor(2), lambda: ProcessPoolExecutor(2)],
                         ids=['threads', 'processes'])
def test_plan_many_on_a_given_executor_matches_plan(references, make):
    with make() as executor:
        results = ap.plan_many(PROBLEMS, executor)
        assert_same(results, references)
        # The executor given is left running for the caller.
        assert executor.submit(sum, [1, 2]).result() == 3


def local_cluster(**options):
    """A Dask cluster in this process, every socket on 127.0.0.1, no dashboard (its HTTP
    server, which Dask starts anyway, on a free loopback port)."""
    distributed = pytest.importorskip('distributed')
    return distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address='127.0.0.1:0',
        worker_dashboard_address='127.0.0.1:0', scheduler_kwargs={'dashboard': False},
        **options)


def test_plan_many_on_a_dask_cluster_matches_plan(references):
    distributed = pytest.importorskip('distributed')
    with local_cluster() as cluster, distributed.Client(cluster) as client:
        results = ap.plan_many(PROBLEMS, client.get_executor())
    assert_same(results, references)


def test_plan_many_takes_solver_overrides_and_a_generator(references):
    results = ap.plan_many((p for p in PROBLEMS[:2]), workers=1, grid_points=25)
    assert [r.settings['grid_points'] for r in results] == [25, 25]
    assert all(r.success for r in results)


def test_plan_many_of_nothing_is_nothing():
    assert ap.plan_many([], workers=1) == []


def test_results_come_back_in_order():
    pairs = [(3, 'd'), (0, 'a'), (2, 'c'), (1, 'b'), (4, 'e')]
    assert list(in_order(pairs)) == sorted(pairs)


@pytest.mark.parametrize('line, message', [
    ('not json', 'batch line 1: not JSON'),
    ('42', 'batch line 1: expected a problem mapping or an example name, got int'),
    ('[1, 2]', 'batch line 1: expected a problem mapping or an example name, got list'),
    ('"no_such_example"', "batch line 1: 'no_such_example' is not an example"),
    ('x' * 1_000_001, 'batch line 1: longer than'),
])
def test_bad_batch_line_is_a_failed_problem(line, message):
    ((number, failed),) = list(read_batch([line]))
    assert number == 1 and isinstance(failed, ap.PlanResult)
    assert failed.status is ap.PlanStatus.INVALID_PROBLEM
    assert failed.message.startswith(message)


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, '-m', 'aghf_planner.cli', *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def write_batch(path: Path, lines) -> Path:
    path.write_text('\n'.join(lines) + '\n')
    return path


BATCH_LINES = [json.dumps(PROBLEMS[0]), json.dumps(PROBLEMS[1]), '{"broken": ', '',
               json.dumps(PROBLEMS[2]), json.dumps(PROBLEMS[3])]


def check_output(out: Path, references):
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r['index'] for r in rows] == [0, 1, 2, 3, 4]
    assert [r['line'] for r in rows] == [1, 2, 3, 5, 6]  # the blank line 4 is no problem
    assert [r['name'] for r in rows] == ['parallel_parking', 'di', None, 'bad system',
                                         'double_integrator_free_velocity']
    expected = [references[0], references[1], None, references[2], references[3]]
    for row, want in zip(rows, expected):
        if want is None:
            assert not row['success'] and row['status_name'] == 'INVALID_PROBLEM'
            assert row['message'].startswith('batch line 3: not JSON')
            continue
        assert (row['success'], row['status_name']) == (want.success, want.status.name)
        if want.success:
            np.testing.assert_allclose([row['terminal_time'], row['energy']],
                                       [want.terminal_time, want.energy], rtol=1e-9)


def test_cli_batch_writes_one_line_per_problem_in_order(tmp_path, references):
    batch = write_batch(tmp_path / 'problems.jsonl', BATCH_LINES)
    out = tmp_path / 'out' / 'results.jsonl'
    proc = run_cli('--batch', str(batch), '-o', str(out), '--workers', '2')
    assert proc.returncode == 1, proc.stderr  # some problems failed
    check_output(out, references)
    assert proc.stderr.strip().splitlines()[-1].startswith('5 of 5 problems done, 2 failed')


def test_cli_batch_on_a_dask_scheduler(tmp_path, references):
    batch = write_batch(tmp_path / 'problems.jsonl', BATCH_LINES)
    out = tmp_path / 'results.jsonl'
    with local_cluster(protocol='tcp', host='127.0.0.1', scheduler_port=0) as cluster:
        assert cluster.scheduler_address.startswith('tcp://127.0.0.1:')
        proc = run_cli('--batch', str(batch), '-o', str(out), '--dask',
                       cluster.scheduler_address, '--quiet')
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr == ''
    check_output(out, references)


def test_cli_batch_all_planned_exits_zero(tmp_path):
    batch = write_batch(tmp_path / 'ok.jsonl', ['"double_integrator_free_velocity"'] * 3)
    out = tmp_path / 'ok_out.jsonl'
    proc = run_cli('--batch', str(batch), '-o', str(out), '--workers', '1')
    assert proc.returncode == 0, proc.stderr
    assert [json.loads(line)['success'] for line in out.read_text().splitlines()] == [True] * 3


@pytest.mark.parametrize('args, message', [
    (['--batch', 'b.jsonl'], '--batch: give -o OUT.jsonl'),
    (['--batch', 'b.jsonl', '-o', 'o.jsonl', '--example', 'parallel_parking'],
     '--batch: a problem file or --example does not go with --batch'),
    (['--batch', 'b.jsonl', '-o', 'o.jsonl', '--plot', 'figs'], '--plot does not go with'),
    (['--batch', 'b.jsonl', '-o', 'o.jsonl', '--workers', '0'], '--workers: a positive'),
    (['--example', 'parallel_parking', '--dask', 'tcp://127.0.0.1:1'],
     '--workers and --dask go with --batch'),
    (['--batch', 'missing.jsonl', '-o', 'o.jsonl'], 'missing.jsonl: No such file'),
    (['--batch', 'b.jsonl', '-o', 'o.jsonl', '--dask', 'tcp://127.0.0.1:1'],
     "--dask: cannot connect to 'tcp://127.0.0.1:1'"),
])
def test_cli_batch_usage_errors_are_one_line(tmp_path, args, message):
    write_batch(tmp_path / 'b.jsonl', ['"parallel_parking"'])
    proc = subprocess.run([sys.executable, '-m', 'aghf_planner.cli', *args], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT='2s'))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert message in proc.stderr


class Terminal(io.StringIO):
    """A text stream that says it is a terminal (for the progress bar)."""

    def isatty(self):
        return True


@pytest.mark.parametrize('stream, live', [(Terminal(), True), (io.StringIO(), False)])
def test_progress_bar_is_drawn_on_a_terminal_only(stream, live):
    from aghf_planner.cli import Progress

    bar = Progress(4, stream)
    for done in range(1, 5):
        bar.update(done, failed=done // 2)
    bar.close()
    text = stream.getvalue()
    assert ('\r[' + '#' * Progress.WIDTH + '] 4/4  2 failed' in text) == live
    assert text.splitlines()[-1].startswith('4 of 4 problems done, 2 failed, in ')


class KillsItsWorker:
    """A problem whose unpickling ends the worker process at once (as the OOM killer would)."""

    def __reduce__(self):
        return os._exit, (3,)


def test_a_worker_that_dies_fails_its_plans_and_a_new_pool_goes_on():
    problems = ['double_integrator_free_velocity', KillsItsWorker(),
                *['double_integrator_free_velocity'] * 24]
    results = ap.plan_many(problems, workers=1)
    assert len(results) == len(problems)
    assert results[1].status is ap.PlanStatus.INTERNAL_ERROR
    assert 'did not come back from its worker' in results[1].message
    assert all(r.success or r.status is ap.PlanStatus.INTERNAL_ERROR for r in results)
    assert results[-1].success, 'the problems after the break were not planned'


def test_a_given_executor_that_breaks_fails_the_rest_without_raising():
    with ProcessPoolExecutor(1) as executor:
        results = ap.plan_many(['double_integrator_free_velocity', KillsItsWorker(),
                                *['double_integrator_free_velocity'] * 20], executor)
    assert len(results) == 22
    assert results[1].status is ap.PlanStatus.INTERNAL_ERROR
    assert results[-1].status is ap.PlanStatus.INTERNAL_ERROR
    assert 'Broken' in results[-1].message
