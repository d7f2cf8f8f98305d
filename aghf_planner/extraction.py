"""Step S4: the control in true time, T, the energy, and the integrated path.

On each interval of the flowed curve, ``w = F_bar^{-1}(x_t - h)`` at the midpoint gives the
control part ``c`` (for free terminal time ``c = a u``). True time advances by ``dt a^2`` per
interval (``tau~`` of the paper), the true control is ``c / a``, and the energy is
``sum dt |c|^2 = int |u(r)|^2 dr``. The returned control trajectory holds the control at the
nodes, linearly interpolated in between; the integrated path is the true dynamics driven by
exactly that interpolant (RK4 with a few substeps per interval), from the curve's first point.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .flow import Discretization


@dataclass(frozen=True)
class Extraction:
    """The extracted plan in true time."""

    time: np.ndarray
    controls: np.ndarray
    states: np.ndarray
    terminal_time: float
    energy: float


def extract(disc: Discretization, X: np.ndarray, substeps: int = 1,
            control_bounds: np.ndarray | None = None) -> Extraction:
    """Controls at the nodes in true time, T, E and the integrated path for curve ``X``.

    With ``control_bounds`` (m, 2) the nodal controls are clipped to them before the path is
    integrated, so the returned controls respect the bounds and the path is what they drive.
    """
    model = disc.model
    time, u_mid, _ = _true_inputs(disc, X)
    c = disc.residual(X)[:, model.control_slice]
    energy = float(np.sum(disc.dt * np.sum(c**2, axis=1)))
    controls = _nodal(time, u_mid)
    if control_bounds is not None:
        controls = np.clip(controls, control_bounds[:, 0], control_bounds[:, 1])
    states = drive(model, X[0, : model.system.n], time, controls, substeps)
    return Extraction(
        time=time,
        controls=controls,
        states=states,
        terminal_time=float(time[-1]),
        energy=energy,
    )


def slip_path_end(disc: Discretization, X: np.ndarray, substeps: int = 1) -> np.ndarray:
    """The end of the path driven by the controls *and* the curve's slip ``F_c c``.

    That path follows the curve but for the discretisation, so its miss of the goal is the
    discretisation error, and its distance to the integrated path is what the slip costs.
    """
    model = disc.model
    time, u_mid, c_mid = _true_inputs(disc, X)
    inputs = _nodal(time, np.hstack([u_mid, c_mid]))
    return drive(model, X[0, : model.system.n], time, inputs, substeps, slip=True)[-1]


def midpoint_controls(disc: Discretization, X: np.ndarray) -> np.ndarray:
    """The curve's controls at the interval midpoints, in true time (before any clipping)."""
    return _true_inputs(disc, X)[1]


def _true_inputs(disc: Discretization, X: np.ndarray):
    """Node times, the controls and the complement's slip per interval, in true time."""
    model = disc.model
    w = disc.residual(X)
    c = w[:, model.control_slice]
    slip = w[:, : model.system.n - model.system.m]
    if model.free_terminal_time:  # dx/dtau = h + F (c / a) + F_c (slip / a^2)
        a = ((X[:-1, model.scale_index] + X[1:, model.scale_index]) / 2)[:, None]
        c, slip = c / a, slip / a**2
    return disc.true_time(X), c, slip


def _nodal(time: np.ndarray, u_mid: np.ndarray) -> np.ndarray:
    """Interval-midpoint values to node values: linear in time, extrapolated at the ends."""
    t_mid = (time[:-1] + time[1:]) / 2
    if len(t_mid) == 1:
        return np.repeat(u_mid, 2, axis=0)
    out = np.empty((len(time), u_mid.shape[1]))
    for j in range(u_mid.shape[1]):
        out[1:-1, j] = np.interp(time[1:-1], t_mid, u_mid[:, j])
        out[0, j] = u_mid[0, j] + (time[0] - t_mid[0]) * (u_mid[1, j] - u_mid[0, j]) / (
            t_mid[1] - t_mid[0]
        )
        out[-1, j] = u_mid[-1, j] + (time[-1] - t_mid[-1]) * (u_mid[-1, j] - u_mid[-2, j]) / (
            t_mid[-1] - t_mid[-2]
        )
    return out


class PathDiverged(ArithmeticError):
    """The integrated path left the dynamics' domain or blew up (at ``time``)."""

    def __init__(self, time: float):
        super().__init__(f'the integrated path is not finite from t = {time:.3g}')
        self.time = time


def drive(model, x0: np.ndarray, time: np.ndarray, inputs: np.ndarray, substeps: int = 1,
          slip: bool = False) -> np.ndarray:
    """:func:`integrate_path` of the model's dynamics (``slip``: driven by the controls and the
    slip), by its compiled kernel when it has one; the same steps and the same errors."""
    kernel = model.kernel
    if kernel is None:
        return integrate_path(model.slip_dynamics if slip else model.dynamics, x0, time, inputs,
                              substeps)
    with np.errstate(all='ignore'):  # a state that leaves the domain is not finite: raised
        return _finite(kernel.path(slip, x0, time, inputs, substeps), time)


DENSE_SAMPLES = 8
"""Samples per interval of the path that obstacles' clearance is measured along."""


def dense_path(model, ex: Extraction, samples: int = DENSE_SAMPLES) -> np.ndarray:
    """The integrated path at ``samples`` points per interval, through its nodal states (the
    controls linear in between, one RK4 step per sample): between two nodes a path can cross a
    small obstacle that neither node is near."""
    t = ex.time
    if len(t) < 2:
        return ex.states
    fractions = np.arange(samples) / samples
    dense_t = np.append((t[:-1, None] + fractions[None] * np.diff(t)[:, None]).ravel(), t[-1])
    inputs = np.column_stack([np.interp(dense_t, t, u) for u in ex.controls.T])
    try:
        dense = drive(model, ex.states[0], dense_t, inputs.reshape(len(dense_t), -1))
    except PathDiverged:
        return ex.states
    dense[::samples] = ex.states
    return dense


def integrate_path(dynamics, x0: np.ndarray, time: np.ndarray, controls: np.ndarray,
                   substeps: int = 1) -> np.ndarray:
    """Integrate ``xdot = f(x, u(t))`` with ``u`` linear between nodes, RK4, at the nodes.

    ``dynamics`` is scalar (math-module) code, called on lists; the whole path is one call of
    straight-line code for the system's sizes (:func:`_rk4_path`): for one path of a few
    states that is several times faster than numpy's small arrays. A value outside its domain
    (log of a negative, 1/0, a negative base to a fractional power), an overflow or a
    non-finite state raise :class:`PathDiverged` naming the time, instead of a math error.
    """
    t = time.tolist()
    out = [[float(v) for v in x0]]
    try:
        _rk4_path(len(out[0]), controls.shape[1])(dynamics, t, controls.tolist(), substeps, out)
    except (ArithmeticError, ValueError, TypeError):  # TypeError: math of a complex number
        out.append([np.nan] * len(out[0]))  # the node of the step that failed
    try:
        states = np.array(out, dtype=float)
    except TypeError:  # a negative base to a fractional power is complex in Python, no error:
        real = next(k for k, row in enumerate(out) if any(isinstance(v, complex) for v in row))
        states = np.array(out[:real] + [[np.nan] * len(out[0])], dtype=float)  # left there
    return _finite(states, time)


def _finite(states: np.ndarray, time: np.ndarray) -> np.ndarray:
    """``states`` when every node's is finite, else :class:`PathDiverged` at the node before the
    first that is not (or where the states end, short of the last node)."""
    finite = np.isfinite(states).all(axis=1)
    if len(states) < len(time) or not finite.all():
        bad = len(states) if finite.all() else int(np.argmin(finite))  # the first bad node
        raise PathDiverged(float(time[max(bad - 1, 0)]))
    return states


@functools.lru_cache(maxsize=None)
def _rk4_path(n: int, m: int):
    """RK4 along a path, ``substeps`` steps per interval, the control linear in time on each, as
    straight-line code for ``n`` states and ``m`` controls: ``(dynamics, t, U, substeps, out)``
    appends the state at each later node to ``out`` (which holds the first).

    The source is made from the two sizes alone (no name or expression of a system is in it).
    """
    def names(prefix: str, count: int) -> str:
        return ', '.join(f'{prefix}{i}' for i in range(count)) + (',' if count == 1 else '')

    def shifted(by: str, k: str) -> str:
        return ', '.join(f'x{i} + {by} * {k}{i}' for i in range(n))

    X = names('x', n)
    lines = [
        'def path(f, t, U, s, out):',
        f'    [{X}] = out[-1]',
        f'    [{names("b", m)}] = U[0]',
        '    for k in range(1, len(t)):',
        f'        {names("a", m)} = {names("b", m)}',
        f'        [{names("b", m)}] = U[k]',
        '        h = (t[k] - t[k - 1]) / s',
        *(f'        d{j} = (b{j} - a{j}) / s' for j in range(m)),
        '        for j in range(s):',
        *(f'            p{j} = a{j} + j * d{j}; q{j} = p{j} + 0.5 * d{j}; r{j} = p{j} + d{j}'
          for j in range(m)),
        f'            [{names("k", n)}] = f([{X}], [{names("p", m)}])',
        f'            [{names("l", n)}] = f([{shifted("0.5 * h", "k")}], [{names("q", m)}])',
        f'            [{names("m", n)}] = f([{shifted("0.5 * h", "l")}], [{names("q", m)}])',
        f'            [{names("n", n)}] = f([{shifted("h", "m")}], [{names("r", m)}])',
        *(f'            x{i} = x{i} + h / 6 * (k{i} + 2 * l{i} + 2 * m{i} + n{i})'
          for i in range(n)),
        f'        out.append([{X}])',
    ]
    namespace: dict = {}
    # Safe to run: the text is this template and two integers, never a user's text.
    exec(compile('\n'.join(lines), f'<rk4 path n={n} m={m}>', 'exec'), namespace)
    return namespace['path']
