"""The planner node's solver process: :func:`aghf_planner.plan` in a child process that the node
can always stop.

The core checks a plan's time limit and cancel flag between the steps of its flow and polish,
not inside one: not in the symbolic derivation before the flow (sympy, steps S1-S2; a dense
16-state system takes seconds), and not inside one step of scipy's integrator, which can take
for ever (``x' = exp(exp(exp(exp(x))))*y`` from ``x = 0.5``: one BDF step still running after
15 minutes). Run in a thread, such a plan would keep the node busy, deaf to cancels and unable
to shut down. Run here, it is killed: the node answers TIMEOUT or CANCELLED a short grace
(:data:`KILL_GRACE`) after the limit or the cancel, and a fresh process takes the next plan. A
solver process that dies (a crash, the OOM killer) is an answer too (SOLVER_FAILED), never a
hang.

A :class:`multiprocessing.Process` of the ``spawn`` context (a fresh interpreter: forking a
process that runs DDS threads is unsafe), talking over a :func:`multiprocessing.Pipe`:
``('ready', pid)`` once its built-in models are derived, then for each plan sent
``(problem, timeout, want_snapshots)`` any number of ``('snapshot', Snapshot)`` and one
``('result', PlanResult)``. The cancel flag is a shared boolean without a lock (``RawValue``):
a ``multiprocessing.Event`` takes a lock to be read, and a child killed while it read one (it
reads the flag at every step) would leave the node blocked at its next set or clear. No ROS
here: the child plans with the core only. As every spawned process, the child first imports
the parent's main module (the node's; a script that starts a SolverProcess needs the ``if
__name__ == '__main__':`` guard).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import wait
from typing import Any, NamedTuple

from .result import PlanResult, PlanStatus, Snapshot

KILL_GRACE = 2.0
"""Seconds a plan may overrun its time limit, or ignore a cancel, before its process is killed."""

START_TIMEOUT = 120.0
"""Seconds the solver process may take to import the core and say it is ready."""

RECYCLE_RSS_BYTES = 2 << 30
"""A solver process whose resident memory grew over this after a plan is replaced (2 GiB)."""

POLL_PERIOD = 0.05
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_CONTEXT = multiprocessing.get_context('spawn')


class Sent(NamedTuple):
    """A problem sent to the child: when, and the monotonic deadline of its plan."""

    t0: float
    deadline: float


def _stopped(status: PlanStatus, message: str, t0: float) -> PlanResult:
    return PlanResult(success=False, status=status, message=message,
                      solve_seconds=time.monotonic() - t0)


def _rss_bytes(pid: int) -> int:
    try:
        with open(f'/proc/{pid}/status') as status:
            for line in status:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


class SolverProcess:
    """One child process that plans one problem at a time (callers serialise :meth:`plan`).

    ``log`` gets one-line notes (started, ready, killed, died). The process is started at once,
    so it imports the core and derives the built-in models while the node starts up.
    """

    def __init__(self, log: Callable[[str], None] = lambda _text: None,
                 kill_grace: float = KILL_GRACE) -> None:
        self._log = log
        self._grace = kill_grace
        self._lock = threading.Lock()
        self._cancel = _CONTEXT.RawValue(ctypes.c_bool, False)
        self._proc: multiprocessing.process.BaseProcess | None = None
        self._conn: multiprocessing.connection.Connection | None = None
        self._ready = False
        self._pending = False  # a problem was sent whose result has not been read yet
        self._closed = False
        self.started = 0
        self.start()
        _warm_up_parent()

    @property
    def pid(self) -> int | None:
        """The solver process's pid, None when there is none."""
        proc = self._proc
        return proc.pid if proc is not None else None

    # --- life cycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Start the process unless one is running (or :meth:`close` was called)."""
        with self._lock:
            if self._closed or (self._proc is not None and self._proc.is_alive()):
                return
            self._discard_locked()
            ours, theirs = _CONTEXT.Pipe()
            proc = _CONTEXT.Process(target=_serve, args=(theirs, self._cancel),
                                    name='aghf_solver', daemon=True)
            proc.start()
            theirs.close()  # the child's end: now only the child holds it (EOF when it dies)
            self._proc, self._conn, self._ready = proc, ours, False
            self.started += 1
        self._log(f'solver process {proc.pid} started')

    def close(self, grace: float | None = None) -> None:
        """End the process: ask it to finish, SIGKILL after ``grace`` s (default: the kill grace;
        0 kills at once, from any thread, also while another one plans); idempotent."""
        with self._lock:
            self._closed = True
            proc, conn = self._proc, self._conn
            if proc is None:
                return
            if grace != 0.0:
                conn.close()  # EOF: the child ends its loop
                proc.join(self._grace if grace is None else grace)
            if proc.is_alive():
                proc.kill()
            proc.join()

    def _discard_locked(self) -> None:
        proc, conn, self._proc, self._conn = self._proc, self._conn, None, None
        self._pending = False
        if conn is not None:
            conn.close()
        if proc is not None:
            if proc.is_alive():
                proc.kill()
            proc.join()
            proc.close()

    def _kill(self, why: str) -> None:
        with self._lock:
            pid = self.pid
            self._discard_locked()
        self._log(f'solver process {pid} killed: {why}')
        self.start()

    def _died(self) -> str:
        with self._lock:
            proc = self._proc
            code = None
            if proc is not None:
                proc.join(self._grace)  # closed its pipe: it is ending (or ends at the kill)
                code = proc.exitcode
            self._discard_locked()
        how = f'killed by signal {-code}' if code is not None and code < 0 else f'exit {code}'
        if not self._closed:  # after close() its end is no news
            self._log(f'solver process died ({how})')
        self.start()
        return how

    def _receive(self, timeout: float) -> Any:
        """The next message, None if none came within ``timeout`` s; EOFError once the process
        has ended."""
        conn, proc = self._conn, self._proc
        if conn is None or proc is None:
            raise EOFError('the solver process was closed')
        if not wait([conn, proc.sentinel], timeout):
            return None
        if conn.poll():
            return conn.recv()
        raise EOFError('the solver process ended')

    def wait_ready(self, timeout: float, stop: Callable[[], bool] = lambda: False) -> bool:
        """True once the process has said it is ready (models derived); False if ``timeout`` s
        pass or ``stop()`` holds first (it goes on starting, for the next plan)."""
        deadline = time.monotonic() + timeout
        while not self._ready:
            message = self._receive(POLL_PERIOD)
            if message is not None and message[0] == 'ready':
                self._ready = True
                self._log(f'solver process {message[1]} ready')
            elif stop() or time.monotonic() > deadline:
                return False
        return True

    # --- one plan ------------------------------------------------------------------------------
    def send_if_ready(self, problem: Any, *, timeout: float, snapshots: bool) -> Sent | None:
        """Send ``problem`` to the process now if it is ready (its models derived), so that it
        plans while the caller goes on; None if it is not (then :meth:`plan` starts it). The
        caller owns the process as for :meth:`plan`, and passes the :class:`Sent` to it next."""
        t0 = time.monotonic()
        proc = self._proc
        if not self._ready or self._pending or proc is None or not proc.is_alive():
            return None
        try:
            self._send(problem, timeout, snapshots)
        except (EOFError, OSError):  # it is dying: plan() restarts it, or says it died
            return None
        return Sent(t0, t0 + timeout)

    def _send(self, problem: Any, timeout: float, snapshots: bool) -> None:
        conn = self._conn
        if conn is None:
            raise EOFError('the solver process was closed')
        self._cancel.value = False
        conn.send((problem, timeout, snapshots))
        self._pending = True

    def plan(self, problem: Any, *, timeout: float,
             on_snapshot: Callable[[Snapshot], None] | None = None,
             should_stop: Callable[[], bool] | None = None,
             sent: Sent | None = None) -> PlanResult:
        """``aghf_planner.plan(problem, ...)`` in the child; never raises, never outlives
        ``timeout`` (or a cancel) by more than the grace. With ``sent`` (from
        :meth:`send_if_ready`), the child has ``problem`` already: only its answer is awaited."""
        if sent is not None:
            t0, deadline = sent
        else:
            t0 = time.monotonic()
            deadline = t0 + timeout
        stop = should_stop or (lambda: False)
        try:
            if sent is None:
                if self._pending:  # a plan sent before whose answer nobody read: it is stale
                    self._kill('the answer of a plan sent before was never read')
                self.start()
                if not self.wait_ready(min(timeout, START_TIMEOUT), stop):
                    if stop():
                        return _stopped(PlanStatus.CANCELLED, 'cancelled before planning began',
                                        t0)
                    if time.monotonic() > deadline:
                        return _stopped(PlanStatus.TIMEOUT, 'the time limit ran out while the '
                                        'solver process was starting', t0)
                    self._kill(f'not ready in {START_TIMEOUT:g} s')
                    return _stopped(PlanStatus.INTERNAL_ERROR, 'internal error: the solver '
                                    f'process did not start in {START_TIMEOUT:g} s', t0)
                self._send(problem, max(deadline - time.monotonic(), 1e-6),
                           on_snapshot is not None)
            return self._await_result(t0, deadline, stop, on_snapshot)
        except (EOFError, OSError) as exc:
            how = self._died()
            return _stopped(PlanStatus.INTERNAL_ERROR,
                            f'internal error: the solver process died ({how}: {exc})', t0)
        except Exception as exc:  # last fallback: on_snapshot failed while the child plans on
            self._kill(f'the snapshot callback failed ({exc})')  # its messages would be stale
            return _stopped(PlanStatus.INTERNAL_ERROR, f'internal error: {exc}', t0)

    def _await_result(self, t0: float, deadline: float, stop: Callable[[], bool],
                      on_snapshot: Callable[[Snapshot], None] | None) -> PlanResult:
        cancelled_at = None
        while True:
            message = self._receive(POLL_PERIOD)
            if message is not None and message[0] == 'result':
                self._pending = False
                return message[1]
            if message is not None and on_snapshot is not None:
                on_snapshot(message[1])
            now = time.monotonic()
            if cancelled_at is None and stop():
                cancelled_at = now
                self._cancel.value = True
            if cancelled_at is not None and now > cancelled_at + self._grace:
                self._kill(f'its plan ignored a cancel for {self._grace:g} s')
                return _stopped(PlanStatus.CANCELLED, 'cancelled (in a step the solver cannot '
                                'interrupt: its process was stopped)', t0)
            if now > deadline + self._grace:
                self._kill(f'its plan overran its time limit by {self._grace:g} s')
                return _stopped(
                    PlanStatus.TIMEOUT,
                    f'the time limit ran out ({deadline - t0:g} s) in a step the solver cannot '
                    'interrupt (the symbolic derivation, or one integrator step of a system '
                    'that overflows), so its process was stopped: raise timeout, or simplify '
                    'the system',
                    t0)

    def recycle_if_big(self) -> None:
        """Replace the process if its memory grew past :data:`RECYCLE_RSS_BYTES` (call it
        between plans: reading /proc takes 0.1-0.2 ms, better spent after an answer is out)."""
        pid = self.pid
        if pid is not None and _rss_bytes(pid) > RECYCLE_RSS_BYTES:
            self._kill(f'its memory grew over {RECYCLE_RSS_BYTES >> 20} MiB')


# --- the child -------------------------------------------------------------------------------
def _die_with_parent() -> None:
    """SIGKILL when the node dies (Linux), so a killed node leaves no solver running."""
    if sys.platform.startswith('linux'):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass
    if os.getppid() == 1:
        os._exit(0)


def _warm_up_parent() -> None:
    """In the node: the built-in systems known (parsed, or from the model cache), so that
    checking the first request of one needs neither sympy nor a parse."""
    from .systems import warm_up

    warm_up()


def _warm_up() -> None:
    """Have the built-in systems' models ready (from the model cache, or derived) before the
    first request, so that it pays no derivation; then plan the parking example once, so that
    it pays none of a first plan's one-time costs (lazy imports, first calls) either."""
    from .model import warm_up
    from .planner import plan
    from .problem import EXAMPLES, load_problem

    try:
        warm_up()
        plan(load_problem(EXAMPLES['parallel_parking']))
    except Exception as exc:  # last fallback: a plan derives what the warm-up could not
        print(f'solver process: warm-up failed: {exc}', file=sys.stderr)


def _serve(conn: multiprocessing.connection.Connection, cancel: Any) -> None:
    """The child's loop: plan each problem received, until the node closes the pipe."""
    _die_with_parent()
    # Ctrl-C in a terminal reaches the whole process group: the node stops this process.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The node's threads block its stop signals (aghf_planner.node.run); a child inherits that.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    from .planner import plan

    _warm_up()
    try:
        conn.send(('ready', os.getpid()))
        while True:
            problem, timeout, snapshots = conn.recv()
            result = plan(problem, timeout=timeout, should_stop=lambda: cancel.value,
                          on_snapshot=(lambda s: conn.send(('snapshot', s))) if snapshots
                          else None)
            conn.send(('result', result))
    except (EOFError, BrokenPipeError):  # the node closed its end, or is gone
        return
