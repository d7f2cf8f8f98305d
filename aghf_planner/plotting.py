"""PNG figures of a plan: the curve's s-evolution (the paper's Fig. 1), controls, path, A(s).

Used by ``aghf-plan --plot`` and by ``aghf-replay --plot`` (from a recording alone), so both
draw the same pictures. matplotlib (the ``plot`` extra) runs headless (Agg); importing this
module without it raises :class:`~aghf_planner.console.MissingExtraError`, which the CLIs print
as one line.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .console import import_extra
from .result import PlanResult, Snapshot

import_extra('matplotlib', 'plot', 'plotting').use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

if TYPE_CHECKING:
    from .sweep import SweepPoint

FIGSIZE = (8.0, 6.0)
DPI = 100
PLOT_NAMES = ('curve_evolution.png', 'controls.png', 'path.png', 'action.png')


def _save(fig, path: Path, legend_ax=None) -> Path:
    """Grid and legend on ``legend_ax`` (if given), lay out, write the PNG, free the figure."""
    if legend_ax is not None:
        legend_ax.grid(True, alpha=0.3)
        legend_ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _axes_states(names: Sequence[str]) -> list[int]:
    """Indices of up to three states to draw: x, y and a heading when present, else the first."""
    preferred = [n for n in ('x', 'y', 'theta', 'yaw', 'z') if n in names][:3]
    idx = [list(names).index(n) for n in preferred]
    idx += [i for i in range(len(names)) if i not in idx][: 3 - len(idx)]
    return idx[:3]


def pick_snapshots(snapshots: Sequence[Snapshot], count: int = 4) -> list[Snapshot]:
    """The first, the last and log-spaced ones in between (as s = 0, 1e-4, 1e-3, 1)."""
    if len(snapshots) <= count:
        return list(snapshots)
    s = np.array([max(sn.s, 1e-300) for sn in snapshots])
    targets = np.logspace(np.log10(s[1]), np.log10(s[-1]), count - 1)[:-1]
    chosen = {0, len(snapshots) - 1}
    chosen.update(int(np.argmin(np.abs(np.log(s[1:]) - np.log(t)))) + 1 for t in targets)
    return [snapshots[i] for i in sorted(chosen)]


Obstacles = Sequence[Mapping]
"""Obstacles as :meth:`aghf_planner.obstacles.Obstacles.describe` gives them (a grid drawn
only when it carries its cells)."""


def draw_obstacles(ax, obstacles: Obstacles, z_range: tuple[float, float] | None = None) -> None:
    """Discs (with their margins dashed) and occupied grid cells in the (x, y) plane; in a 3-D
    panel the discs as cylinders over ``z_range`` (the drawn curve's third state)."""
    phi = np.linspace(0, 2 * np.pi, 73)
    for o in obstacles:
        if 'radius' in o:
            cx, cy = o['center'][:2]
            r, m = o['radius'], o.get('margin', 0.0)
            if z_range is None:
                ax.fill(cx + r * np.cos(phi), cy + r * np.sin(phi), color='0.6', alpha=0.6)
                if m > 0:
                    ax.plot(cx + (r + m) * np.cos(phi), cy + (r + m) * np.sin(phi), 'k:', lw=1)
            else:
                z = np.array(z_range)
                ax.plot_surface(cx + r * np.cos(phi)[None], cy + r * np.sin(phi)[None],
                                np.repeat(z[:, None], len(phi), axis=1), color='0.6', alpha=0.3)
        elif 'grid' in o and z_range is None:
            cells = np.asarray(o['grid'])
            occupied = np.ma.masked_where((cells < o.get('threshold', 50)) & (cells >= 0),
                                          np.ones(cells.shape))
            h, w = cells.shape
            x0, y0 = o['origin']
            res = o['resolution']
            ax.imshow(occupied, origin='lower', cmap='Greys', vmin=0, vmax=1.5, alpha=0.6,
                      extent=(x0, x0 + w * res, y0, y0 + h * res))


def plot_curve_evolution(snapshots: Sequence[Snapshot], names: Sequence[str], path: Path,
                         obstacles: Obstacles = ()) -> Path:
    """The curve in (x, y, theta) (or the first states) at several s, one panel each."""
    chosen = pick_snapshots(snapshots)
    idx = _axes_states(names)
    fig = plt.figure(figsize=FIGSIZE, dpi=DPI)
    cols = 2 if len(chosen) > 1 else 1
    rows = int(np.ceil(len(chosen) / cols))
    zs = [float(f(sn.states[:, idx[-1]])) for sn in chosen for f in (np.min, np.max)]
    z_range = (min(zs), max(zs)) if zs else (0.0, 1.0)  # one cylinder height for every panel
    for k, snap in enumerate(chosen):
        X = snap.states
        if len(idx) == 3:
            ax = fig.add_subplot(rows, cols, k + 1, projection='3d')
            ax.plot(X[:, idx[0]], X[:, idx[1]], X[:, idx[2]], 'k-', lw=1.5)
            ax.set_zlabel(names[idx[2]])
            if [names[i] for i in idx[:2]] == ['x', 'y']:
                draw_obstacles(ax, obstacles, z_range)
        else:
            ax = fig.add_subplot(rows, cols, k + 1)
            ax.plot(X[:, idx[0]], X[:, idx[1]], 'k-', lw=1.5)
            if [names[i] for i in idx[:2]] == ['x', 'y']:
                draw_obstacles(ax, obstacles)
        ax.set_xlabel(names[idx[0]])
        ax.set_ylabel(names[idx[1]])
        ax.set_title(f's = {snap.s:.3g}   A = {snap.action:.4g}', fontsize=9)
    fig.suptitle('AGHF: the curve x(., s) as s grows')
    return _save(fig, path)


def plot_controls(result: PlanResult, path: Path) -> Path:
    """The extracted control in true time."""
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    for j, name in enumerate(result.control_names):
        ax.plot(result.time, result.controls[:, j], lw=1.5, label=name)
    ax.set_xlabel('t (true time)')
    ax.set_ylabel('u(t)')
    ax.set_title(f'extracted control: T = {result.terminal_time:.4f}, E = {result.energy:.4f}')
    return _save(fig, path, ax)


def plot_path(result: PlanResult, final_curve: Snapshot | None, path: Path,
              obstacles: Obstacles = ()) -> Path:
    """The integrated path against the flowed curve (in the plane, or each state in time)."""
    names = list(result.state_names)
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    if 'x' in names and 'y' in names:
        ix, iy = names.index('x'), names.index('y')
        draw_obstacles(ax, obstacles)
        ax.plot(result.states[:, ix], result.states[:, iy], 'b-', lw=2, label='integrated path')
        if final_curve is not None:
            ax.plot(final_curve.states[:, ix], final_curve.states[:, iy], 'r--', lw=1,
                    label='flowed curve x(., s_final)')
        ax.set_xlabel('x')
        ax.set_ylabel('y')
        ax.set_aspect('equal', adjustable='datalim')
    else:
        for i, name in enumerate(names):
            line, = ax.plot(result.time, result.states[:, i], lw=2, label=f'{name} (integrated)')
            if final_curve is not None:
                ax.plot(final_curve.time, final_curve.states[:, i], '--', color=line.get_color(),
                        lw=1, label=f'{name} (curve)')
        ax.set_xlabel('t (true time)')
    ax.set_title(f'integrated path (endpoint error {result.endpoint_error:.2e})')
    return _save(fig, path, ax)


def plot_action(history: np.ndarray, path: Path) -> Path:
    """The action A(s) along the flow, log-log."""
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    h = np.asarray(history)
    keep = h[:, 0] > 0
    ax.loglog(h[keep, 0], h[keep, 1], 'k.-', lw=1)
    ax.set_xlabel('s')
    ax.set_ylabel('A(x(., s))')
    ax.set_title('action along the heat flow')
    ax.grid(True, which='both', alpha=0.3)
    return _save(fig, path)


def plot_energy_sweep(points: Sequence[SweepPoint], free: PlanResult | None, path: Path
                      ) -> Path:
    """Energy against fixed terminal time along one family, failed points marked, with the
    free-terminal-time plan at its minimum (Fig. 3)."""
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    ok = [p for p in points if p.success]
    failed = [p for p in points if not p.success]
    ax.plot([p.terminal_time for p in ok], [p.energy for p in ok], 'ko-', label='fixed T')
    if failed:  # drawn at the top of the family's range: their energies mean nothing
        top = max((p.energy for p in ok), default=1.0)
        ax.plot([p.terminal_time for p in failed], [top] * len(failed), 'rx', ms=9,
                label='fixed T: failed (no plan within the tolerance)')
    if free is not None and free.success:
        ax.plot([free.terminal_time], [free.energy], 'r*', ms=15,
                label=f'free T: T = {free.terminal_time:.4f}')
    ax.set_xlabel('T')
    ax.set_ylabel('E')
    ax.set_title('energy against terminal time')
    return _save(fig, path, ax)


def write_plots(result: PlanResult, snapshots: Sequence[Snapshot], out_dir: str | Path,
                obstacles: Obstacles = ()) -> list[Path]:
    """All the figures of one plan into ``out_dir`` (the obstacles drawn in the plane);
    returns the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if snapshots:
        written.append(plot_curve_evolution(snapshots, result.state_names,
                                            out / PLOT_NAMES[0], obstacles))
    if result.time.size:
        written.append(plot_controls(result, out / PLOT_NAMES[1]))
        written.append(plot_path(result, snapshots[-1] if snapshots else None,
                                 out / PLOT_NAMES[2], obstacles))
    if len(result.action_history):
        written.append(plot_action(result.action_history, out / PLOT_NAMES[3]))
    return written
