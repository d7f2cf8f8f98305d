"""The aghf-plan command line: outputs, plots and one-line errors for bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

PLAN = [sys.executable, '-m', 'aghf_planner.cli']


def run(*args, cwd=None):
    return subprocess.run([*PLAN, *map(str, args)], capture_output=True, text=True, timeout=300,
                          cwd=cwd)


def test_example_writes_plan_json(tmp_path):
    out = tmp_path / 'plan.json'
    r = run('--example', 'parallel_parking', '-o', out)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    for key in ('success', 'message', 'terminal_time', 'energy', 'endpoint_error', 'time',
                'states', 'controls', 'state_names', 'control_names', 'action_history',
                'solve_seconds', 'settings'):
        assert key in data
    assert data['success'] is True
    assert data['terminal_time'] == pytest.approx(1.4072, rel=0.01)
    assert np.array(data['states']).shape == (len(data['time']), 3)
    assert data['settings']['penalty'] == 1000.0
    assert 'T = 1.407' in r.stdout


def test_plot_writes_the_figures(tmp_path):
    r = run('--example', 'parallel_parking', '--plot', tmp_path / 'plots')
    assert r.returncode == 0, r.stderr
    from matplotlib.image import imread

    for name in ('curve_evolution.png', 'controls.png', 'path.png', 'action.png'):
        img = imread(tmp_path / 'plots' / name)
        assert img.shape[:2] == (600, 800)
        assert img.std() > 0.01  # not blank


def test_sweep_plots_energy_against_terminal_time(tmp_path):
    r = run('--example', 'parallel_parking', '--plot', tmp_path, '--sweep-terminal-time',
            '1.2:2.0:3')
    assert r.returncode == 0, r.stderr
    assert (tmp_path / 'energy_vs_terminal_time.png').stat().st_size > 1000


BAD = {
    'unknown_system': ('system: boat\nstart: [0]\ngoal: [1]\nterminal_time: 1\n',
                       'unknown system'),
    'wrong_start_length': ('system: unicycle\nstart: [0, 0]\ngoal: [0, 1, 0]\n'
                           'terminal_time: 1\n', 'start: expected 3 numbers'),
    'nan_goal': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, .nan, 0]\nterminal_time: 1\n',
                 'goal[1]'),
    'inf_time': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\nterminal_time: .inf\n',
                 'terminal_time'),
    'negative_time': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\n'
                      'terminal_time: -1\n', 'terminal_time: must be positive'),
    'zero_time': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\nterminal_time: 0\n',
                  'terminal_time: must be positive'),
    'unknown_key': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\nterminal_time: 1\n'
                    'speed: 3\n', 'unknown key'),
    'unknown_solver_key': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\n'
                           'terminal_time: 1\nsolver: {lambda: 3}\n', 'solver: unknown'),
    'mask_length': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\nterminal_time: 1\n'
                    'goal_free: [true]\n', 'goal_free: expected 3'),
    'mask_type': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\nterminal_time: 1\n'
                  'goal_free: [1, 0, 0]\n', 'goal_free[0]'),
    'bad_yaml': ('system: [unicycle\n', 'invalid YAML'),
    'not_a_mapping': ('- 1\n- 2\n', 'expected a mapping'),
    'grid_points': ('system: unicycle\nstart: [0, 0, 0]\ngoal: [0, 1, 0]\nterminal_time: 1\n'
                    'solver: {grid_points: 2}\n', 'grid_points'),
    'python_tag': ('!!python/object/apply:os.system ["echo hi"]\n', 'invalid YAML'),
}


@pytest.mark.parametrize('case', sorted(BAD))
def test_bad_input_exits_with_one_line(tmp_path, case):
    text, expected = BAD[case]
    path = tmp_path / 'problem.yaml'
    path.write_text(text)
    r = run(path, '-o', tmp_path / 'plan.json')
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert expected in lines[0]
    assert 'Traceback' not in r.stderr
    assert not (tmp_path / 'plan.json').exists()


def test_missing_file_is_one_line(tmp_path):
    r = run(tmp_path / 'nope.yaml')
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert 'cannot read' in r.stderr


def test_malicious_expression_runs_no_code(tmp_path):
    marker = tmp_path / 'pwned'
    text = (
        'system:\n  states: [x, y]\n  controls: [u]\n'
        f"  drift: [\"__import__('os').system('touch {marker}')\", 0]\n"
        '  inputs: [[0], [1]]\n'
        'start: [0, 0]\ngoal: [1, 0]\nterminal_time: 1\n'
    )
    path = tmp_path / 'evil.yaml'
    path.write_text(text)
    r = run(path, '-o', tmp_path / 'plan.json', cwd=tmp_path)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and 'not allowed' in r.stderr
    assert not marker.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['evil.yaml']


@pytest.mark.parametrize('spec', ['x', '1:1e300:3', '2:1:3', '1:2:1'])
def test_usage_errors_are_one_line(spec):
    r = run('--example', 'parallel_parking', '--sweep-terminal-time', spec)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = run()
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_a_sweep_whose_every_point_fails_exits_one_saying_so(tmp_path):
    # T from 1e-320 on: every fixed-T plan is refused (the action is not finite)
    r = run('--example', 'parallel_parking', '--sweep-terminal-time', '1e-320:2e-320:2')
    assert r.returncode == 1, r.stdout + r.stderr
    assert 'every point of the energy sweep failed' in r.stderr
