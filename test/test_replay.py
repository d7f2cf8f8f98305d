"""aghf-replay on real recordings: the summary (without the solver's imports), the plots from
the file alone (and one line without matplotlib), truncated and bad files, and --publish
delivering the recorded curves to a subscriber over loopback DDS."""

import json
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from matplotlib.image import imread

from aghf_planner import load_problem, plan
from aghf_planner.plotting import PLOT_NAMES, write_plots
from aghf_planner.recording import FlowRecorder
from aghf_planner.replay import current_summary, plan_result, read_recording
from aghf_planner.replay import main as replay_main

REPLAY = [sys.executable, '-m', 'aghf_planner.replay']


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    problem = load_problem('parallel_parking')
    path = tmp_path_factory.mktemp('replay') / 'parking.mcap'
    seen = []
    with FlowRecorder(path, problem) as rec:
        def on_snapshot(snap):
            seen.append(snap)
            rec.on_snapshot(snap)

        result = plan(problem, on_snapshot=on_snapshot)
        rec.finish(result)
    return path, result, seen


def run_main(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        replay_main([str(a) for a in args])
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_summary(recorded):
    path, result, seen = recorded
    r = subprocess.run([*REPLAY, str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert 'state: complete' in out
    assert 'system: unicycle' in out and 'problem: parallel_parking' in out
    assert f'snapshots: {len(seen)}   s: 0 .. {seen[-1].s:.4g}' in out
    assert f'T = {result.terminal_time:.6g}' in out and f'E = {result.energy:.6g}' in out
    assert f'endpoint error = {result.endpoint_error:.3g}' in out
    assert 'plan: CONVERGED (0)' in out
    assert f'/aghf/curve  nav_msgs/msg/Path  {len(seen)} messages' in out


def test_summary_imports_neither_the_solver_nor_matplotlib(recorded):
    """aghf-replay FILE (and the recorder's package) loads no sympy, scipy, matplotlib or
    rclpy (1.6 s of imports)."""
    code = ('import json, sys\n'
            'import aghf_planner.recording\n'
            'from aghf_planner.replay import run\n'
            f'code = run([{str(recorded[0])!r}])\n'
            'heavy = {"sympy", "scipy", "matplotlib", "rclpy", "aghf_planner.planner"}\n'
            'print(json.dumps([code, sorted(heavy & set(sys.modules))]))\n')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    summary, last = r.stdout.rstrip('\n').rsplit('\n', 1)
    assert 'state: complete' in summary
    assert json.loads(last) == [0, []]


@pytest.mark.parametrize('entry,args', [
    ('aghf_planner.cli', ['--example', 'parallel_parking', '--plot', '{tmp}/plots']),
    ('aghf_planner.replay', ['{file}', '--plot', '{tmp}/plots']),
])
def test_plot_without_matplotlib_says_how_to_get_it(recorded, tmp_path, entry, args):
    """--plot with matplotlib unimportable: one line naming the plot extra, exit 2, before any
    plan or summary."""
    argv = [a.format(tmp=tmp_path, file=recorded[0]) for a in args]
    code = ('import runpy, sys\n'
            'sys.modules["matplotlib"] = None  # import matplotlib: ImportError\n'
            f'sys.argv = ["x", *{argv!r}]\n'
            f'runpy.run_module({entry!r}, run_name="__main__")\n')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count('\n') == 1 and 'Traceback' not in r.stderr
    assert 'matplotlib' in r.stderr and "pip install 'aghf_planner[plot]'" in r.stderr
    assert r.stdout == '' and not (tmp_path / 'plots').exists()


def test_plot_from_the_file_alone(recorded, tmp_path):
    path, result, seen = recorded
    r = subprocess.run([*REPLAY, str(path), '--plot', str(tmp_path / 'replayed')],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for name in PLOT_NAMES:
        img = imread(tmp_path / 'replayed' / name)
        assert img.shape[:2] == (600, 800)
        assert img.std() > 0.01 and (img[..., :3] < 0.5).mean() > 0.002  # not blank
    # The s-evolution is drawn from exactly the snapshots the plan made.
    write_plots(result, seen, tmp_path / 'direct')
    np.testing.assert_array_equal(imread(tmp_path / 'replayed' / 'curve_evolution.png'),
                                  imread(tmp_path / 'direct' / 'curve_evolution.png'))


def test_rebuilt_plan_result(recorded):
    path, result, seen = recorded
    got = plan_result(read_recording(path))
    assert got.success and got.status == result.status and got.message == result.message
    assert got.terminal_time == result.terminal_time and got.energy == result.energy
    assert got.endpoint_error == result.endpoint_error
    assert got.state_names == result.state_names and got.control_names == result.control_names
    np.testing.assert_array_equal(got.states, result.states)
    np.testing.assert_array_equal(got.controls, result.controls)
    np.testing.assert_allclose(got.time, result.time, atol=1e-9)  # nanosecond durations
    np.testing.assert_array_equal(got.action_history, [(s.s, s.action) for s in seen])


def test_a_summary_of_an_older_file_reads_under_the_keys_of_plan_result_summary(recorded):
    result = recorded[1]
    old = {**result.summary(), 'T': result.terminal_time, 'E': result.energy}
    del old['terminal_time'], old['energy']
    assert current_summary(old) == result.summary()
    assert read_recording(recorded[0]).summary == result.summary()


def test_truncated_file(recorded, tmp_path, capsys):
    path = tmp_path / 'cut.mcap'
    data = recorded[0].read_bytes()
    path.write_bytes(data[: len(data) // 2])
    code, out, err = run_main(capsys, path, '--plot', tmp_path / 'plots')
    assert code == 0, err
    assert 'TRUNCATED' in out and 'plan: not recorded' in out
    got = read_recording(path)
    assert got.truncated and 1 <= len(got.snapshots) < len(recorded[2])
    assert (tmp_path / 'plots' / 'curve_evolution.png').exists()


def test_bad_input_is_one_line_and_exit_2(recorded, tmp_path, capsys):
    text = tmp_path / 'notes.mcap'
    text.write_text('not an mcap file\n')
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    cases = [
        ((tmp_path / 'missing.mcap',), 'cannot open'),
        ((text,), 'not an MCAP file'),
        ((empty,), 'not an MCAP file'),
        ((tmp_path,), 'cannot open'),
        ((recorded[0], '--publish', '--topics', '/nope'), 'unknown topic(s) /nope'),
        ((recorded[0], '--rate', '0'), '--rate'),
    ]
    for args, needle in cases:
        code, out, err = run_main(capsys, *args)
        assert code == 2, (args, err)
        assert err.count('\n') == 1 and needle in err and err.startswith('aghf-replay: error:')
    # The console script the same way: one line, no traceback.
    r = subprocess.run([*REPLAY, str(text)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and 'Traceback' not in r.stderr and r.stderr.count('\n') == 1


def test_publish_delivers_the_recorded_curves(recorded, ros_env, tmp_path):
    import rclpy
    from nav_msgs.msg import Path as PathMsg
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    path, _, seen = recorded
    rclpy.init()
    proc = None
    try:
        node = rclpy.create_node('aghf_replay_test')
        curves, problems = [], []
        node.create_subscription(
            PathMsg, '/aghf/curve', curves.append,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(
            String, '/aghf/problem', problems.append,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        log = open(tmp_path / 'replay.log', 'w')
        proc = subprocess.Popen(
            [*REPLAY, str(path), '--publish', '--rate', '20', '--wait', '20', '--quiet',
             '--topics', '/aghf/curve', '/aghf/problem'],
            env=ros_env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 45
        while time.monotonic() < deadline and (len(curves) < len(seen) or not problems):
            rclpy.spin_once(node, timeout_sec=0.1)
        assert proc.wait(timeout=30) == 0, (tmp_path / 'replay.log').read_text()
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        rclpy.try_shutdown()
    assert len(curves) == len(seen), (tmp_path / 'replay.log').read_text()
    assert '"system": "unicycle"' in problems[0].data
    for msg, snap in zip(curves, seen, strict=True):
        xy = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses])
        np.testing.assert_array_equal(xy, snap.states[:, :2])
        assert msg.header.frame_id == 'map'
    assert shutil.which('aghf-replay')  # the console script is installed
