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

Protocol over private pipes, length-prefixed pickles (both ends are this module):

- child -> parent (its stdout): ``('ready', pid)`` once, then for each plan any number of
  ``('snapshot', seq, Snapshot)`` and one ``('result', seq, PlanResult)``;
- parent -> child (its stdin): ``('plan', seq, problem, timeout, want_snapshots)``; EOF ends it;
- parent -> child (the cancel pipe): ``seq`` as 8 bytes, asking plan ``seq`` to stop.

No ROS here: the child imports only the core.
"""

from __future__ import annotations

import ctypes
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from .result import PlanResult, PlanStatus, Snapshot

KILL_GRACE = 2.0
"""Seconds a plan may overrun its time limit, or ignore a cancel, before its process is killed."""

START_TIMEOUT = 120.0
"""Seconds the solver process may take to import the core and say it is ready."""

RECYCLE_RSS_BYTES = 2 << 30
"""A solver process whose resident memory grew over this after a plan is replaced (2 GiB)."""

POLL_PERIOD = 0.05
_HEADER = struct.Struct('>Q')
_SEQ = struct.Struct('>q')
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _send(fd: int, message: Any) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


class _Reader:
    """Length-prefixed pickles from a pipe, with a timeout per read."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._buffer = bytearray()
        os.set_blocking(fd, False)

    def _frame(self) -> Any:
        if len(self._buffer) < _HEADER.size:
            return None
        (size,) = _HEADER.unpack_from(self._buffer)
        if len(self._buffer) < _HEADER.size + size:
            return None
        data = bytes(self._buffer[_HEADER.size:_HEADER.size + size])
        del self._buffer[:_HEADER.size + size]
        return pickle.loads(data)

    def read(self, timeout: float) -> Any:
        """The next message, None if none came within ``timeout`` s; EOFError at end of pipe."""
        deadline = time.monotonic() + timeout
        while True:
            message = self._frame()
            if message is not None:
                return message
            remaining = deadline - time.monotonic()
            if remaining < 0:
                return None
            ready, _, _ = select.select([self.fd], [], [], remaining)
            if not ready:
                return None
            try:
                chunk = os.read(self.fd, 1 << 20)
            except BlockingIOError:
                continue
            if not chunk:
                raise EOFError('the solver process closed its pipe')
            self._buffer += chunk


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

    ``log`` gets one-line notes (started, killed, died). The process is started at once, so it
    imports the core while the node starts up.
    """

    def __init__(self, log: Callable[[str], None] = lambda _text: None,
                 kill_grace: float = KILL_GRACE) -> None:
        self._log = log
        self._grace = kill_grace
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._reader: _Reader | None = None
        self._cancel_w = -1
        self._ready = False
        self._closed = False
        self._seq = 0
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
            if self._closed or (self._proc is not None and self._proc.poll() is None):
                return
            self._discard_locked()
            cancel_r, cancel_w = os.pipe()
            try:
                self._proc = subprocess.Popen(
                    [sys.executable, '-m', 'aghf_planner.solver_process', str(cancel_r)],
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(cancel_r,),
                    close_fds=True,
                )
            finally:
                os.close(cancel_r)
            os.set_blocking(cancel_w, False)
            self._cancel_w = cancel_w
            self._reader = _Reader(self._proc.stdout.fileno())
            self._ready = False
            self.started += 1
            self._log(f'solver process {self._proc.pid} started')

    def close(self, grace: float | None = None) -> None:
        """End the process: EOF on its stdin, then SIGKILL after ``grace`` s (default: the kill
        grace; 0 kills at once, as the node does at shutdown); idempotent."""
        with self._lock:
            self._closed = True
            proc = self._proc
            if proc is None:
                return
            try:
                proc.stdin.close()
            except OSError:
                pass
            try:
                proc.wait(timeout=self._grace if grace is None else grace)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            self._discard_locked()

    def _discard_locked(self) -> None:
        proc, self._proc, self._reader = self._proc, None, None
        if self._cancel_w >= 0:
            os.close(self._cancel_w)
            self._cancel_w = -1
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            for pipe in (proc.stdin, proc.stdout):
                try:
                    pipe.close()
                except OSError:
                    pass

    def _kill(self, why: str) -> None:
        with self._lock:
            pid = self.pid
            self._discard_locked()
        self._log(f'solver process {pid} killed: {why}')
        self.start()

    def _died(self) -> str:
        with self._lock:
            proc, code = self._proc, None
            if proc is not None:
                try:
                    code = proc.wait(timeout=self._grace)
                except subprocess.TimeoutExpired:  # closed its pipe but lives on: end it
                    proc.kill()
                    code = proc.wait()
            self._discard_locked()
        how = f'killed by signal {-code}' if code is not None and code < 0 else f'exit {code}'
        if not self._closed:  # after close() its end is no news
            self._log(f'solver process died ({how})')
        self.start()
        return how

    # --- one plan ------------------------------------------------------------------------------
    def plan(self, problem: Any, *, timeout: float,
             on_snapshot: Callable[[Snapshot], None] | None = None,
             should_stop: Callable[[], bool] | None = None) -> PlanResult:
        """``aghf_planner.plan(problem, ...)`` in the child; never raises, never outlives
        ``timeout`` (or a cancel) by more than the grace."""
        t0 = time.monotonic()
        deadline = t0 + timeout
        stop = should_stop or (lambda: False)
        self.start()
        try:
            if not self._ready and not self._wait_ready(t0, deadline, stop):
                if stop():
                    return _stopped(PlanStatus.CANCELLED, 'cancelled before planning began', t0)
                return _stopped(PlanStatus.TIMEOUT, 'the time limit ran out while the solver '
                                'process was starting', t0)
            self._seq += 1
            seq = self._seq
            _send(self._proc.stdin.fileno(),
                  ('plan', seq, problem, max(deadline - time.monotonic(), 1e-6),
                   on_snapshot is not None))
            return self._await_result(seq, t0, deadline, stop, on_snapshot)
        except (EOFError, BrokenPipeError, ConnectionError) as exc:
            how = self._died()
            return _stopped(PlanStatus.INTERNAL_ERROR,
                            f'internal error: the solver process died ({how}: {exc})', t0)

    def _wait_ready(self, t0: float, deadline: float, stop: Callable[[], bool]) -> bool:
        while True:
            message = self._reader.read(POLL_PERIOD)
            if message is not None and message[0] == 'ready':
                self._ready = True
                return True
            now = time.monotonic()
            if stop() or now > deadline:
                return False  # not ready yet: it goes on starting, for the next plan
            if now - t0 > START_TIMEOUT:
                self._kill(f'not ready in {START_TIMEOUT:g} s')
                raise EOFError(f'the solver process did not start in {START_TIMEOUT:g} s')

    def _await_result(self, seq: int, t0: float, deadline: float, stop: Callable[[], bool],
                      on_snapshot: Callable[[Snapshot], None] | None) -> PlanResult:
        cancelled_at = None
        while True:
            message = self._reader.read(POLL_PERIOD)
            if message is not None and message[1] == seq:
                if message[0] == 'result':
                    self._recycle_if_big()
                    return message[2]
                if message[0] == 'snapshot' and on_snapshot is not None:
                    on_snapshot(message[2])
                continue
            now = time.monotonic()
            if cancelled_at is None and stop():
                cancelled_at = now
                try:
                    os.write(self._cancel_w, _SEQ.pack(seq))
                except BlockingIOError:
                    pass
            if cancelled_at is not None and now > cancelled_at + self._grace:
                self._kill(f'plan {seq} ignored its cancel for {self._grace:g} s')
                return _stopped(PlanStatus.CANCELLED, 'cancelled (in a step the solver cannot '
                                'interrupt: its process was stopped)', t0)
            if now > deadline + self._grace:
                self._kill(f'plan {seq} overran its time limit by {self._grace:g} s')
                return _stopped(
                    PlanStatus.TIMEOUT,
                    f'the time limit ran out ({deadline - t0:g} s) in a step the solver cannot '
                    'interrupt (the symbolic derivation, or one integrator step of a system '
                    'that overflows), so its process was stopped: raise timeout, or simplify '
                    'the system',
                    t0)

    def _recycle_if_big(self) -> None:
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
    first request, so that it pays no derivation."""
    from .model import warm_up

    try:
        warm_up()
    except Exception as exc:  # last fallback: a plan derives what the warm-up could not
        print(f'solver process: model warm-up failed: {exc}', file=sys.stderr)


def _child(cancel_fd: int) -> int:
    _die_with_parent()
    # Ctrl-C in a terminal reaches the whole process group: the node stops this process.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The node's threads block its stop signals (aghf_planner.node.run); a child inherits that.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    # The pipes are the protocol's alone: stray output goes to stderr (the node's log).
    inp, out = os.dup(0), os.dup(1)
    os.dup2(2, 1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    os.set_blocking(cancel_fd, False)
    from .planner import plan

    _warm_up()
    reader = _Reader(inp)
    _send(out, ('ready', os.getpid()))
    cancelled: set[int] = set()
    while True:
        try:
            message = reader.read(3600.0)
        except EOFError:
            return 0
        if message is None or message[0] != 'plan':
            continue
        _, seq, problem, timeout, snapshots = message
        cancelled.difference_update({s for s in cancelled if s < seq})

        def should_stop(seq=seq, cancelled=cancelled) -> bool:
            try:
                data = os.read(cancel_fd, 4096)
            except BlockingIOError:
                data = b''
            for (s,) in _SEQ.iter_unpack(data[:len(data) - len(data) % _SEQ.size]):
                cancelled.add(s)
            return seq in cancelled

        def on_snapshot(snapshot: Snapshot, seq=seq) -> None:
            _send(out, ('snapshot', seq, snapshot))

        result = plan(problem, on_snapshot=on_snapshot if snapshots else None,
                      should_stop=should_stop, timeout=timeout)
        _send(out, ('result', seq, result))


if __name__ == '__main__':
    try:
        raise SystemExit(_child(int(sys.argv[1])))
    except (BrokenPipeError, KeyboardInterrupt):
        raise SystemExit(0) from None
