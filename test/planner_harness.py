"""Helpers for the tests that talk to a real planner node process over DDS on loopback.

The node runs as ``python -m aghf_planner.node`` in a process of its own, in the environment of
the ``ros_env_module`` fixture (loopback discovery, this run's own ROS_DOMAIN_ID).
"""
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import rclpy
import yaml

import msg_adapters
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner import EXAMPLES, ros_client

ROOT = Path(__file__).resolve().parent.parent
PARAMS_FILE = ROOT / 'config' / 'aghf_planner.yaml'
PLANNER = '/aghf_planner'
SERVICE = f'{PLANNER}/plan'
ACTION = f'{PLANNER}/plan_motion'
PR_SET_PDEATHSIG = 1  # linux/prctl.h
DISCOVERY_SETTLE = 0.5
ANSWER_WAIT = 300.0

# About 12 s of planning on an idle machine (penalty 1e6 on 1000 points: the coarse attempt does
# not settle and the flow does at s ~ 1.1), so that a test can cancel, time out or kill it
# mid-plan.
LONG_SOLVER = {'penalty': 1e6, 'grid_points': 1000, 's_max': 1e3}
# About 0.8 s.
MEDIUM_SOLVER = {'penalty': 1e5, 'grid_points': 250, 's_max': 1e3}


def parking_mapping(**solver):
    """The parallel-parking example, with some solver settings changed."""
    example = EXAMPLES['parallel_parking']
    return {**example, 'solver': {**example['solver'], **solver}}


def parking_request(kind=PlanMotionService.Request, **solver):
    """The parallel-parking example as a service request (or action goal) by the adapters."""
    return msg_adapters.request_from_mapping(parking_mapping(**solver), kind)


def big_definition_request(states: int, controls: int = 3, terms: int = 64):
    """A valid system whose definition takes the node about a second to check: every entry a
    balanced sum of ``terms`` products (balanced, to stay within the nesting limit)."""
    names = [f'x{i}' for i in range(states)]

    def entry(i, j):
        items = [f'0.{(i * 7 + j * 3 + k) % 9 + 1}*{names[k % states]}'
                 f'*{names[(k * 5 + i) % states]}' for k in range(terms)]
        while len(items) > 1:
            items = [f'({a}+{b})' for a, b in zip(items[::2], items[1::2], strict=True)]
        return items[0]

    definition = {'states': names, 'controls': [f'u{j}' for j in range(controls)],
                  'drift': [entry(i, 0) for i in range(states)],
                  'inputs': [[entry(i, j + 1) for j in range(controls)] for i in range(states)]}
    return PlanMotionService.Request(
        system_definition=yaml.safe_dump(definition, width=10**9), start=[0.0] * states,
        goal=[0.1] + [0.0] * (states - 1), terminal_time=1.0, grid_points=30, timeout=0.5)


# --- the node's resources (Linux /proc) ---------------------------------------------------------
def proc_stats(pid: int) -> dict[str, int]:
    """``{'rss_kb', 'threads', 'fds'}`` of a live process (Linux /proc)."""
    out = {}
    with open(f'/proc/{pid}/status') as status:
        for line in status:
            key, _, value = line.partition(':')
            if key == 'VmRSS':
                out['rss_kb'] = int(value.split()[0])
            elif key == 'Threads':
                out['threads'] = int(value)
    out['fds'] = len(os.listdir(f'/proc/{pid}/fd'))
    return out


def proc_alive(pid: int) -> bool:
    return os.path.exists(f'/proc/{pid}/status')


# multiprocessing's spawn starts this helper beside the processes it spawns: not a solver.
RESOURCE_TRACKER = b'multiprocessing.resource_tracker'


def child_pids(pid: int) -> list[int]:
    """The pids whose parent is ``pid``: the node's solver process (multiprocessing's resource
    tracker, which holds nothing of the node's, left out)."""
    found = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as stat:
                fields = stat.read().rsplit(')', 1)[1].split()
            with open(f'/proc/{entry}/cmdline', 'rb') as cmdline:
                helper = RESOURCE_TRACKER in cmdline.read()
        except OSError:
            continue
        if int(fields[1]) == pid and not helper:
            found.append(int(entry))
    return sorted(found)


def node_stats(pid: int) -> dict[str, Any]:
    """The node's stats and its solver process's resident memory."""
    stats = proc_stats(pid)
    children = child_pids(pid)
    stats['solver_pids'] = children
    stats['solver_rss_kb'] = sum(proc_stats(c)['rss_kb'] for c in children if proc_alive(c))
    return stats


# --- the node process and its client -------------------------------------------------------------
def _die_with_parent():
    """In the child: SIGTERM when the test process dies, so a killed run leaves no node behind."""
    if sys.platform.startswith('linux'):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


class PlannerProcess:
    """``python -m aghf_planner.node`` (or ``command``) with parameters, its output in ``log``.

    ``namespace`` and ``name`` remap the node's namespace and name (``-r __ns:=``, ``__node:=``).
    """

    def __init__(self, env, log: Path, params_file: Path | None = None, *,
                 command: list[str] | None = None, namespace: str | None = None,
                 name: str | None = None, cwd: Path = ROOT, **parameters):
        self.log = log
        args = [*(command or [sys.executable, '-m', 'aghf_planner.node']), '--ros-args']
        if namespace is not None:
            args += ['-r', f'__ns:={namespace}']
        if name is not None:
            args += ['-r', f'__node:={name}']
        if params_file is not None:
            args += ['--params-file', str(params_file)]
        for name, value in parameters.items():
            args += ['-p', f'{name}:={value}']
        with open(log, 'w') as out:
            self.process = subprocess.Popen(args, env=env, cwd=cwd, stdin=subprocess.DEVNULL,
                                            stdout=out, stderr=subprocess.STDOUT,
                                            preexec_fn=_die_with_parent)

    def alive(self) -> bool:
        return self.process.poll() is None

    def output(self) -> str:
        return self.log.read_text()

    def stop(self) -> int:
        """SIGINT, then SIGKILL if it has not exited within 10 s; the exit code."""
        if self.alive():
            self.process.send_signal(signal.SIGINT)
            try:
                return self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
        return self.process.wait()


class PlannerClient(ros_client.PlannerClient):
    """The package's client (:class:`aghf_planner.ros_client.PlannerClient`) with the tests'
    helpers: raw futures spun with a bound, asserting that the answer came."""

    def __init__(self, name: str = 'aghf_test_client', planner: str = PLANNER):
        super().__init__(planner, node_name=name)

    def wait_for_planner(self, planner: PlannerProcess, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        # The client settles discovery both ways once ready; tests run on a loaded machine, so
        # longer than the client's default.
        while not self.wait_until_ready(0.5, settle=DISCOVERY_SETTLE):
            assert planner.alive(), f'the node exited:\n{planner.output()}'
            assert time.monotonic() < deadline, (
                f'the planner was not discovered in {timeout:g} s:\n{planner.output()}')

    def plan(self, problem, *, wait: float | None = None, **kwargs):
        """The package client's plan, waiting at most ANSWER_WAIT s by default (the package
        waits for ever with the node's default timeout): a lost answer fails a test, never
        hangs it."""
        return super().plan(problem, wait=ANSWER_WAIT if wait is None else wait, **kwargs)

    def spin_until(self, condition, timeout: float) -> bool:
        """Spin until ``condition()`` holds; False if ``timeout`` seconds pass first."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def result(self, future, timeout: float = 60.0):
        assert self.spin_until(future.done, timeout), f'no answer in {timeout:g} s'
        return future.result()

    def call(self, request, timeout: float = 60.0):
        """A service call's response."""
        return self.result(self.service.call_async(request), timeout)

    def timed_call(self, request, timeout: float = 60.0):
        """A service call's response, and the seconds it took."""
        t0 = time.monotonic()
        answer = self.call(request, timeout)
        return answer, time.monotonic() - t0

    def send_goal(self, goal, feedback=None, timeout: float = 30.0):
        """The goal handle (accepted or not) of an action goal."""
        return self.result(self.action.send_goal_async(goal, feedback_callback=feedback),
                           timeout)


def planner_fixtures(name: str, params_file: Path | None = None, *,
                     start: Callable[[dict, Path], Any] | None = None, record: bool = False,
                     **parameters):
    """The module-scoped fixtures ``planner`` and ``client`` of a test module, as a pair.

    ``planner`` is a node process with the ROS ``parameters`` (and ``params_file``) on this run's
    DDS domain, logging into a folder of its own (``record``: recording there too), stopped after
    the module; ``start(env, folder)`` starts something else instead (it must have ``alive()``,
    ``output()`` and ``stop()``). ``client`` is a :class:`PlannerClient` named for the module
    that has discovered it, inside one rclpy.init()/shutdown() pair.
    """

    @pytest.fixture(scope='module')
    def planner(ros_env_module, tmp_path_factory):
        folder = tmp_path_factory.mktemp(f'{name}_planner')
        if start is not None:
            process = start(ros_env_module, folder)
        else:
            recording = {'recording_dir': str(folder)} if record else {}
            process = PlannerProcess(ros_env_module, folder / 'node.log', params_file,
                                     **recording, **parameters)
        yield process
        process.stop()

    @pytest.fixture(scope='module')
    def client(planner):
        rclpy.init()
        try:
            client = PlannerClient(f'aghf_{name}_client')
            client.wait_for_planner(planner)
            yield client
            client.destroy()
        finally:
            rclpy.shutdown()

    return planner, client
