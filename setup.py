"""ament_python package aghf_planner: the AGHF planning core, CLI and ROS 2 node."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'aghf_planner'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*', 'msg_adapters', 'msg_adapters.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
        (f'share/{PACKAGE}/launch', glob('launch/*.py')),
    ],
    python_requires='>=3.10',
    install_requires=['numpy', 'scipy', 'sympy', 'PyYAML'],
    extras_require={
        # The tests cover every extra: recording and replay (mcap), plots (plot);
        # colcon-common-extensions: test/test_colcon.py builds this repo with colcon.
        'test': ['pytest', 'hypothesis', 'ruff', 'mcap', 'mcap-ros2-support', 'rosbags',
                 'matplotlib', 'colcon-common-extensions', 'dask[distributed]'],
        'bench': ['casadi'],
        # FlowRecorder writes with mcap and rosbags' typestore; aghf-replay reads with
        # mcap_ros2's decoder.
        'mcap': ['mcap', 'mcap-ros2-support', 'rosbags'],
        'plot': ['matplotlib'],
        'dask': ['dask[distributed]'],
    },
    zip_safe=True,
    maintainer='aghf_planner maintainers',
    maintainer_email='aghf-planner@example.com',
    description='AGHF motion planning for affine control systems with drift, as a ROS 2 service.',
    license='BSD-3-Clause',
    # entry_points: in setup.cfg, where colcon's ament_python_install_package reads them too.
)
