"""The ROS workspace route: a plain ``colcon build`` in a temporary workspace whose src/ holds this
repository builds aghf_planner and aghf_interfaces, and the node started from install/ (found as
``ros2 run aghf_planner aghf-planner-node`` finds it) plans over DDS on loopback.

colcon comes from the venv (colcon-common-extensions, in setup.py's test extras); the build
takes a minute or two, most of it compiling the interfaces' type support.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
from planner_harness import ROOT, PlannerClient, PlannerProcess, parking_mapping

from msg_adapters import ErrorCode

COLCON = shutil.which('colcon', path=f'{ROOT / ".venv" / "bin"}{os.pathsep}{os.environ["PATH"]}')
PAPER_T = 1.4072
needs_colcon = pytest.mark.skipif(
    COLCON is None, reason='colcon is not installed (scripts/setup.sh installs it)')


def _sourced(setup: str, env: dict[str, str]) -> dict[str, str]:
    """The environment after ``source setup`` in bash, from ``env``."""
    out = subprocess.run(['bash', '-c', f'source "{setup}" && env -0'], env=env,
                         capture_output=True, check=True, timeout=60).stdout
    return dict(item.split('=', 1) for item in out.decode().split('\0') if '=' in item)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory, ros_env_module):
    """A colcon workspace with this repository in src/, built."""
    ws = tmp_path_factory.mktemp('colcon_ws')
    (ws / 'src').mkdir()
    (ws / 'src' / 'aghf_planner').symlink_to(ROOT, target_is_directory=True)
    listed = subprocess.run([COLCON, 'list'], cwd=ws, env=ros_env_module, capture_output=True,
                            text=True, timeout=120)
    log = ws / 'colcon_build.log'
    with open(log, 'w') as out:
        built = subprocess.run([COLCON, 'build', '--event-handlers', 'console_cohesion-'],
                               cwd=ws, env=ros_env_module, stdin=subprocess.DEVNULL,
                               stdout=out, stderr=subprocess.STDOUT, timeout=900)
    assert built.returncode == 0, log.read_text()[-5000:]
    return ws, listed.stdout, log.read_text()


@pytest.fixture(scope='module')
def installed_env(workspace, ros_env_module):
    ws, _, _ = workspace
    return _sourced(str(ws / 'install' / 'setup.bash'), ros_env_module)


@needs_colcon
def test_colcon_finds_the_root_package_and_builds_both_ament_packages(workspace):
    ws, listed, log = workspace
    assert listed.split() == ['aghf_planner', 'src/aghf_planner', '(ros.ament_cmake)'], listed
    assert 'Summary: 1 package finished' in log
    index = ws / 'install' / 'aghf_planner' / 'share' / 'ament_index' / 'resource_index'
    assert {p.name for p in (index / 'packages').iterdir()} >= {'aghf_planner',
                                                                'aghf_interfaces'}
    assert (index / 'rosidl_interfaces' / 'aghf_interfaces').is_file()


@needs_colcon
def test_the_install_provides_the_packages_share_files_and_types(workspace, installed_env,
                                                                 tmp_path):
    ws, _, _ = workspace
    install = ws / 'install' / 'aghf_planner'
    probe = (
        'import aghf_interfaces, aghf_planner, msg_adapters\n'
        'from aghf_interfaces.action import PlanMotion\n'
        'from aghf_interfaces.srv import PlanMotion as S\n'
        'from ament_index_python.packages import get_package_share_directory as share\n'
        'print(aghf_interfaces.__file__, aghf_planner.__file__, msg_adapters.__file__)\n'
        "print(share('aghf_planner'), share('aghf_interfaces'))\n"
    )
    done = subprocess.run([sys.executable, '-c', probe], cwd=tmp_path, env=installed_env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    paths = done.stdout.split()
    assert all(p.startswith(str(install)) for p in paths), paths
    share = install / 'share' / 'aghf_planner'
    assert (share / 'config' / 'aghf_planner.yaml').is_file()
    assert (share / 'launch' / 'aghf_planner.launch.py').is_file()
    assert (share / 'package.xml').is_file()
    assert (install / 'share' / 'aghf_interfaces' / 'srv' / 'PlanMotion.srv').is_file()


def _ros2_run(env: dict[str, str], package: str, executable: str) -> str:
    """The file ``ros2 run PACKAGE EXECUTABLE`` would start: <prefix>/lib/<package>/<exe>, with
    the package's prefix from the ament index (ros2cli has no PyPI wheels for the venv)."""
    done = subprocess.run(
        [sys.executable, '-c', 'import sys\n'
         'from ament_index_python.packages import get_package_prefix\n'
         f'print(get_package_prefix({package!r}))'],
        env=env, capture_output=True, text=True, timeout=60, check=True)
    path = os.path.join(done.stdout.strip(), 'lib', package, executable)
    assert os.access(path, os.X_OK), path
    return path


@needs_colcon
def test_the_installed_node_plans(workspace, installed_env, tmp_path):
    ws, _, _ = workspace
    node_exe = _ros2_run(installed_env, 'aghf_planner', 'aghf-planner-node')
    assert node_exe.startswith(str(ws / 'install'))
    params = ws / 'install' / 'aghf_planner' / 'share' / 'aghf_planner' / 'config'
    node = PlannerProcess(installed_env, tmp_path / 'node.log', params / 'aghf_planner.yaml',
                          command=[node_exe], cwd=tmp_path)
    rclpy.init()
    client = PlannerClient('aghf_colcon_client')
    try:
        client.wait_for_planner(node, timeout=60)
        answer = client.plan(parking_mapping(), wait=120)
        assert answer.error_code == ErrorCode.NONE, answer.error_msg
        assert answer.terminal_time == pytest.approx(PAPER_T, rel=0.01)
        # The installed client too.
        client_exe = _ros2_run(installed_env, 'aghf_planner', 'aghf-plan-client')
        done = subprocess.run([client_exe, '--example', 'parallel_parking', '--action',
                               '--quiet', '--wait', '30'], env=installed_env, cwd=tmp_path,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              timeout=180)
        assert done.returncode == 0, done.stderr + node.output()
        assert done.stdout.startswith('NONE: T = 1.407'), done.stdout
    finally:
        client.destroy()
        rclpy.try_shutdown()
        assert node.stop() == 0, node.output()
    assert 'Traceback' not in node.output()


def test_the_venv_is_an_ament_prefix_of_aghf_planner(tmp_path):
    """The venv route too: share files and scripts where ament (and ros2 run) look for them."""
    venv = ROOT / '.venv'
    if not (venv / 'bin' / 'python').exists():
        pytest.skip('not run from the venv of scripts/setup.sh')
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert os.path.realpath(get_package_prefix('aghf_planner')) == os.path.realpath(venv)
    share = get_package_share_directory('aghf_planner')
    for item in ('package.xml', 'config/aghf_planner.yaml', 'launch/aghf_planner.launch.py'):
        assert (Path(share) / item).read_bytes() == (ROOT / item).read_bytes(), item
    for script in ('aghf-planner-node', 'aghf-plan-client', 'aghf-plan', 'aghf-replay'):
        assert os.access(venv / 'lib' / 'aghf_planner' / script, os.X_OK), script
