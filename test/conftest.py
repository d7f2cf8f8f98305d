"""Shared pytest helpers.

ROS 2 isolation: a test that starts rclpy (in its own process or in a subprocess) takes the
``ros_env`` fixture *before* ``rclpy.init()``. It keeps DDS discovery on loopback and puts the test
on a DDS domain of this pytest run's own, so parallel runs and a running planner node on the same
machine do not see each other.
"""
import os

import pytest


def ros_domain_id(pid=None):
    """ROS_DOMAIN_ID in 1..100 for this process (derived from its pid)."""
    return 1 + (os.getpid() if pid is None else pid) % 100


@pytest.fixture
def ros_env(monkeypatch):
    """Set the ROS 2 isolation variables in os.environ for one test.

    Returns a copy of the resulting environment, to pass to subprocesses. The variables are
    restored after the test.
    """
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(ros_domain_id()))
    # Either could widen discovery beyond this machine's loopback.
    monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    return dict(os.environ)


@pytest.fixture(scope='module')
def ros_env_module():
    """``ros_env`` for a whole module: one planner node process can then serve all its tests."""
    with pytest.MonkeyPatch.context() as monkeypatch:
        monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        monkeypatch.setenv('ROS_DOMAIN_ID', str(ros_domain_id()))
        monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)
        monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
        yield dict(os.environ)


@pytest.fixture(autouse=True, scope='session')
def model_cache_dir(tmp_path_factory):
    """The derived-model cache of this test run: a fresh folder (0700), never the user's own.

    Set in os.environ, so subprocesses (CLI runs, solver processes) share it.
    """
    folder = tmp_path_factory.mktemp('model_cache')
    folder.chmod(0o700)
    with pytest.MonkeyPatch.context() as monkeypatch:
        monkeypatch.setenv('AGHF_MODEL_CACHE', str(folder))
        yield folder
