"""The core, aghf-plan, recording and aghf-replay's summary work where ROS is not installed."""

import subprocess
import sys

import pytest

BLOCK_ROS = """
import sys
ROS = ('rclpy', 'rcl_interfaces', 'nav_msgs', 'geometry_msgs', 'std_msgs', 'builtin_interfaces',
       'aghf_interfaces', 'rosidl_runtime_py', 'rosidl_parser', 'msg_adapters')
class BlockRos:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ROS:
            raise ModuleNotFoundError(f'No module named {name!r} (blocked: no ROS here)')
        return None
sys.meta_path.insert(0, BlockRos())
"""


@pytest.mark.parametrize('entry,args', [
    ('aghf_planner.cli', ['--example', 'parallel_parking', '-o', '{tmp}/plan.json',
                          '--mcap', '{tmp}/parking.mcap', '--plot', '{tmp}/plots']),
    ('aghf_planner.replay', ['{tmp}/parking.mcap', '--plot', '{tmp}/replayed']),
])
def test_tools_run_with_ros_blocked(tmp_path, entry, args):
    if entry == 'aghf_planner.replay':
        test_tools_run_with_ros_blocked(tmp_path, 'aghf_planner.cli', [
            '--example', 'parallel_parking', '--mcap', '{tmp}/parking.mcap', '--quiet'])
    argv = [a.format(tmp=tmp_path) for a in args]
    code = BLOCK_ROS + f'import runpy; sys.argv = ["x", *{argv!r}]\n' \
        f'runpy.run_module({entry!r}, run_name="__main__")\n'
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert 'blocked' not in r.stderr


def test_importing_the_package_imports_no_ros():
    code = BLOCK_ROS + 'import aghf_planner, aghf_planner.recording, aghf_planner.replay\n' \
        'print(aghf_planner.plan("parallel_parking", grid_points=30).success)\n'
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == 'True'
