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


# Either could widen discovery beyond this machine's loopback.
WIDENING = ('ROS_STATIC_PEERS', 'ROS_LOCALHOST_ONLY')


def isolation() -> dict[str, str]:
    """The variables that keep DDS discovery on loopback and on this run's own domain."""
    return {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': str(ros_domain_id())}


def isolated_env() -> dict[str, str]:
    """A copy of os.environ with the ROS 2 isolation, for a subprocess (bench's own nodes)."""
    env = {name: value for name, value in os.environ.items() if name not in WIDENING}
    return {**env, **isolation()}


def _isolate(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """The ROS 2 isolation set in os.environ (undone with ``monkeypatch``); a copy of it."""
    for name, value in isolation().items():
        monkeypatch.setenv(name, value)
    for name in WIDENING:
        monkeypatch.delenv(name, raising=False)
    return dict(os.environ)


@pytest.fixture
def ros_env(monkeypatch):
    """Set the ROS 2 isolation variables in os.environ for one test.

    Returns a copy of the resulting environment, to pass to subprocesses. The variables are
    restored after the test.
    """
    return _isolate(monkeypatch)


@pytest.fixture(scope='module')
def ros_env_module():
    """``ros_env`` for a whole module: one planner node process can then serve all its tests."""
    with pytest.MonkeyPatch.context() as monkeypatch:
        yield _isolate(monkeypatch)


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
