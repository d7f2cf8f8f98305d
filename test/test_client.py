"""aghf-plan-client as a user runs it: its own process, against a planner node process."""
import json
import shutil
import subprocess
import sys
import time

import pytest
import yaml
from planner_harness import (
    LONG_SOLVER,
    MEDIUM_SOLVER,
    PARAMS_FILE,
    ROOT,
    PlannerProcess,
    parking_mapping,
)


@pytest.fixture(scope='module')
def planner(ros_env_module, tmp_path_factory):
    folder = tmp_path_factory.mktemp('planner')
    process = PlannerProcess(ros_env_module, folder / 'node.log', PARAMS_FILE,
                             feedback_period=0.02, recording_dir=str(folder))
    yield process
    process.stop()


def run_client(env, *args, timeout=120):
    """``python -m aghf_planner.ros_client ARGS``: (exit code, stdout, stderr, seconds)."""
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, '-m', 'aghf_planner.ros_client', *args], env=env,
                          cwd=ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=timeout)
    return done.returncode, done.stdout, done.stderr, time.monotonic() - t0


def _one_line(stderr):
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in stderr, stderr
    return lines[0]


def _problem_file(tmp_path, **solver):
    path = tmp_path / 'problem.yaml'
    path.write_text(yaml.safe_dump(parking_mapping(**solver)))
    return str(path)


def test_the_example_over_the_service(ros_env_module, planner):
    code, out, err, _ = run_client(ros_env_module, '--example', 'parallel_parking', '--wait', '30')
    assert code == 0, err + planner.output()
    assert out.startswith('NONE: T = 1.407'), out
    assert 'E = 21.1' in out and 'endpoint error = 0.000' in out


def test_a_problem_file_over_the_action_with_progress_and_save(ros_env_module, planner,
                                                               tmp_path):
    saved = tmp_path / 'out' / 'plan.json'
    code, out, err, _ = run_client(ros_env_module, _problem_file(tmp_path, **MEDIUM_SOLVER),
                                   '--action', '--save', str(saved), '--wait', '30')
    assert code == 0, err + planner.output()
    assert out.startswith('NONE: T = 1.40'), out
    bars = [line for line in err.splitlines() if line.startswith('[')]
    assert len(bars) >= 3, err
    assert bars[0].startswith('[' + '.' * 30 + ']') and bars[-1].startswith('[###')
    plan = json.loads(saved.read_text())
    assert plan['error_name'] == 'NONE' and plan['success']
    assert plan['terminal_time'] == pytest.approx(1.4072, rel=0.01)
    assert plan['state_names'] == ['x', 'y', 'theta'] and plan['control_names'] == ['u']
    assert len(plan['time']) == len(plan['states']) == len(plan['controls']) == 250
    assert plan['path']['positions'][-1][1] == pytest.approx(1.0, abs=plan['endpoint_error'])


def test_an_error_answer_is_one_line_and_exit_1(ros_env_module, planner, tmp_path):
    code, out, err, _ = run_client(ros_env_module, _problem_file(tmp_path, **LONG_SOLVER),
                                   '--timeout', '0.01', '--wait', '30')
    assert code == 1
    assert _one_line(err).startswith('aghf-plan-client: error: TIMEOUT: ')
    assert out == ''


@pytest.mark.parametrize('content, message', [
    (None, 'cannot read the problem file'),
    ('system: [unicycle\n', 'invalid YAML'),
    ('system: warp_drive\nstart: [0]\ngoal: [1]\nterminal_time: 1\n', 'unknown system'),
    (yaml.safe_dump(parking_mapping(rtol=1e-3)), 'solver.rtol'),
])
def test_a_bad_problem_file_is_one_line_and_exit_2(ros_env_module, tmp_path, content,
                                                    message):
    path = tmp_path / 'problem.yaml'
    if content is not None:
        path.write_text(content)
    code, out, err, _ = run_client(ros_env_module, str(path))
    assert code == 2 and out == ''
    assert message in _one_line(err)


def test_no_node_is_a_clear_message_within_the_wait(ros_env_module):
    env = {**ros_env_module, 'ROS_DOMAIN_ID': str(int(ros_env_module['ROS_DOMAIN_ID']) + 100)}
    code, out, err, seconds = run_client(env, '--example', 'parallel_parking', '--wait', '1')
    assert code == 3 and out == ''
    assert 'the planner node is not available' in _one_line(err)
    assert seconds < 15


def test_the_console_script_with_record(ros_env_module, planner):
    script = shutil.which('aghf-plan-client', path=str(ROOT / '.venv' / 'bin'))
    if script is None:
        script = shutil.which('aghf-plan-client')
    assert script, 'aghf-plan-client is not installed'
    done = subprocess.run([script, '--example', 'parallel_parking', '--record', '--wait', '30'],
                          env=ros_env_module, stdin=subprocess.DEVNULL, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith('NONE: T = 1.407')
    # Recorded, or told why not; the plan stands either way.
    assert 'recording: ' in done.stdout or 'not recorded' in done.stderr


def _readme_example() -> str:
    text = (ROOT / 'README.md').read_text()
    section = text[text.index('#### From Python: `PlannerClient`'):]
    return section[section.index('```python\n') + 10:section.index('\n```\n')]


def test_the_readmes_planner_client_example_runs(ros_env_module, planner):
    code = _readme_example()
    assert 'PlannerClient' in code and len(code.splitlines()) <= 14
    done = subprocess.run([sys.executable, '-c', code], env=ros_env_module, cwd=ROOT,
                          stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr + planner.output()
    lines = done.stdout.splitlines()
    assert lines[0].startswith('NONE 1.407') and lines[0].endswith('(100, 1)'), lines[0]
    feedback = [tuple(map(float, line.split())) for line in lines[1:]]
    assert len(feedback) >= 2 and feedback[0][0] == 0.0
