"""Figures in the manner of the seed's (Figs 6-10). Only the CLI and the report import this."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from piezo_controllers.closed_loop import RunResult  # noqa: E402

from .experiments import last_cycle  # noqa: E402


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _mark_events(ax, events) -> None:
    for t, label in events or ():
        ax.axvline(t, color='0.5', lw=0.8, ls=':')
        ax.annotate(label, (t, 1.0), xycoords=('data', 'axes fraction'), fontsize=7,
                    rotation=90, va='top', ha='right')


def tracking_error(runs: dict[str, RunResult], path: Path, settling: float,
                   axis: int = 0, events=None) -> Path:
    """Tracking error r - x_m against time, one line per controller (seed Fig. 8)."""
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for label, run in runs.items():
        ax.plot(run.t, (run.r[:, axis] - run.y[:, axis]) * 1e9, lw=0.7, label=label)
    ax.axvspan(0, settling, color='0.9', label=f'settling ({settling:g} s, not scored)')
    ax.set_xlabel('time [s]')
    ax.set_ylabel('tracking error [nm]')
    lim = max(np.percentile(np.abs((r.r[:, axis] - r.y[:, axis])[r.t >= settling]), 99.5)
              for r in runs.values()) * 1e9
    ax.set_ylim(-1.5 * lim, 1.5 * lim)
    _mark_events(ax, events)
    ax.legend(fontsize=7)
    return _save(fig, path)


def hysteresis_loops(runs: dict[str, RunResult], path: Path) -> Path:
    """Last-cycle loops: x_m against r and against u (seed Fig. 7)."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.4))
    for label, run in runs.items():
        m = last_cycle(run)
        a1.plot(run.r[m, 0] * 1e6, (run.y[m, 0] - run.r[m, 0]) * 1e9, lw=0.8, label=label)
        a2.plot(run.u[m, 0], run.y[m, 0] * 1e6, lw=0.8, label=label)
    a1.set_xlabel('reference r [um]')
    a1.set_ylabel('x_m - r [nm]')
    a1.set_title('output against reference (deviation)', fontsize=9)
    a2.set_xlabel('voltage u [V]')
    a2.set_ylabel('x_m [um]')
    a2.set_title('output against input voltage', fontsize=9)
    a1.legend(fontsize=7)
    return _save(fig, path)


def sr_curve(sweeps: dict[str, dict], path: Path) -> Path:
    """RMS tracking error against constant dither amplitude (seed Fig. 6)."""
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for label, s in sweeps.items():
        amp = [p['amplitude_m'] for p in s['sweep']]
        err = [p['rms_error_nm'] for p in s['sweep']]
        line, = ax.semilogx(amp, err, 'o-', ms=3, label=label)
        ax.axhline(s['undithered_rms_error_nm'], color=line.get_color(), ls='--', lw=0.8)
    ax.set_xlabel('dither amplitude A_eff [m]')
    ax.set_ylabel('RMS tracking error [nm]')
    ax.set_title('dashed: undithered', fontsize=8)
    ax.legend(fontsize=7)
    return _save(fig, path)


def input_output(runs: dict[str, RunResult], path: Path) -> Path:
    """Measured against desired position for ``multi`` (seed Fig. 9)."""
    fig, ax = plt.subplots(figsize=(4.5, 4))
    for label, run in runs.items():
        ax.plot(run.r[:, 0] * 1e6, run.y[:, 0] * 1e6, lw=0.7, label=label)
    ax.set_xlabel('desired position r [um]')
    ax.set_ylabel('measured position x_m [um]')
    ax.legend(fontsize=7)
    return _save(fig, path)


def contour(runs: dict[str, RunResult], path: Path, settling: float,
            radius: float = 110e-6) -> Path:
    """x-y contour and its radial error (seed Fig. 10)."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.6))
    th = np.linspace(0, 2 * np.pi, 400)
    a1.plot(radius * np.cos(th) * 1e6, radius * np.sin(th) * 1e6, 'k--', lw=0.8,
            label='desired')
    for label, run in runs.items():
        m = run.t >= settling
        a1.plot(run.y[m, 0] * 1e6, run.y[m, 1] * 1e6, lw=0.7, label=label)
        ang = np.arctan2(run.y[m, 1], run.y[m, 0])
        a2.plot(np.degrees(ang), (np.hypot(run.y[m, 0], run.y[m, 1]) - radius) * 1e9, '.',
                ms=1, label=label)
    a1.set_aspect('equal')
    a1.set_xlabel('x [um]')
    a1.set_ylabel('y [um]')
    a2.set_xlabel('angle on the circle [deg]')
    a2.set_ylabel('radial (contour) error [nm]')
    a1.legend(fontsize=7)
    return _save(fig, path)


def dither_level(runs: dict[str, RunResult], path: Path, events=None) -> Path:
    """Adaptive dither level A on x over time."""
    fig, ax = plt.subplots(figsize=(7, 2.8))
    for label, run in runs.items():
        ax.plot(run.t, run.a[:, 0], lw=0.8, label=label)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('dither level A [-]')
    _mark_events(ax, events)
    ax.legend(fontsize=7)
    return _save(fig, path)


def identification_response(t, u, measured, fitted, path: Path) -> Path:
    """Measured against fitted position of both axes, and the residual (``identify``)."""
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for i, name in enumerate('xy'):
        axes[0].plot(t, measured[:, i] * 1e6, lw=0.8, label=f'{name}_m measured')
        axes[0].plot(t, fitted[:, i] * 1e6, lw=0.6, ls='--', label=f'{name}_m fitted')
        axes[1].plot(t, u[:, i], lw=0.6, label=f'u_{name}')
        axes[2].plot(t, (measured[:, i] - fitted[:, i]) * 1e9, lw=0.5, label=f'{name}')
    axes[0].set_ylabel('position [um]')
    axes[1].set_ylabel('applied voltage [V]')
    axes[2].set_ylabel('measured - fitted [nm]')
    axes[2].set_xlabel('time [s]')
    for ax in axes:
        ax.legend(fontsize=7, ncol=2, loc='upper right')
    return _save(fig, path)


def identification_loops(t, u, measured, fitted, path: Path) -> Path:
    """Hysteresis loops, position against applied voltage, measured and fitted overlaid."""
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for i, (ax, name) in enumerate(zip(axes, 'xy')):
        moving = np.abs(u[:, i]) > 0
        ax.plot(u[moving, i], measured[moving, i] * 1e6, lw=0.8, label='measured')
        ax.plot(u[moving, i], fitted[moving, i] * 1e6, lw=0.6, ls='--', label='fitted')
        ax.set_xlabel(f'u_{name} [V]')
        ax.set_ylabel(f'{name}_m [um]')
        ax.set_title(f'axis {name}', fontsize=9)
        ax.legend(fontsize=7)
    return _save(fig, path)
