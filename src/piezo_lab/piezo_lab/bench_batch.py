"""``piezo-lab bench`` section ``batch``: the speed of the numerical core, in this process.

The compiled plant's RK4 sub-steps per second for one axis, against
``scipy.integrate.solve_ivp`` on the same equations and input (same run, accuracy stated:
``max_relative_difference_vs_solve_ivp``), the cost of one 1 kHz plant period of both axes
(``period_cost_paper``, ``period_cost_lab``: what the realtime node pays), and the wall time of
the 20-point ``sr-sweep`` (4 points ``--quick``). Figures are distributions or same-run
ratios.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp

from piezo_stage_sim.dahl import rk4_stage, stage_rhs
from piezo_stage_sim.model import stage_profile, StageParams
from piezo_stage_sim.stage import DahlStage


def _input(n_periods: int, ts: float) -> np.ndarray:
    t = np.arange(n_periods) * ts
    return np.column_stack([61.0 + 61.0 * np.sin(2 * np.pi * t), 30.0 * np.sin(4 * np.pi * t)])


def compiled_run(params: StageParams, u: np.ndarray) -> tuple[np.ndarray, float]:
    """Positions at each period end and the wall time of the compiled kernel alone."""
    state = np.zeros((2, 4))
    axis = params.axis_matrix()
    f_d = np.zeros(2)
    out = np.empty((len(u), 2))
    n, dt = params.substeps, params.command_period / params.substeps
    rk4_stage(state.copy(), u[0], f_d, axis, False, dt, n)  # compile/load outside the clock
    t0 = time.perf_counter()
    for k in range(len(u)):
        rk4_stage(state, u[k], f_d, axis, False, dt, n)
        out[k] = state[:, 0]
    return out, time.perf_counter() - t0


def solve_ivp_run(params: StageParams, u: np.ndarray) -> tuple[np.ndarray, float]:
    """The same trajectory by solve_ivp (LSODA, rtol 1e-8), period by period (exact hold)."""
    ts = params.command_period
    axis = params.axis_matrix()
    y = np.zeros(8)
    out = np.empty((len(u), 2))
    zero = np.zeros(2)
    t0 = time.perf_counter()
    for k in range(len(u)):
        uk = u[k]
        sol = solve_ivp(stage_rhs, (k * ts, (k + 1) * ts), y, method='LSODA', rtol=1e-8,
                        atol=1e-14, args=(lambda _t, uk=uk: uk, lambda _t: zero, axis, False))
        y = sol.y[:, -1]
        out[k] = y.reshape(2, 4)[:, 0]
    return out, time.perf_counter() - t0


def period_cost(profile: str, n: int) -> dict:
    """Distribution of the wall time of one ``measure() + step()`` of both axes [us]."""
    stage = DahlStage(stage_profile(profile))
    u = _input(n, stage.params.command_period)
    samples = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        stage.measure()
        stage.step(u[k])
        samples[k] = time.perf_counter() - t0
    us = samples * 1e6
    return dict(p50_us=float(np.median(us)), p99_us=float(np.percentile(us, 99)),
                max_us=float(us.max()))


def bench_batch(quick: bool) -> dict:
    """The ``batch`` section."""
    from .experiments import sweep
    params = StageParams()
    n_fast = 2000 if quick else 20000
    n_ivp = 100 if quick else 400
    u = _input(n_fast, params.command_period)
    fast, t_fast = compiled_run(params, u)
    ivp, t_ivp = solve_ivp_run(params, u[:n_ivp])
    err = float(np.abs(fast[:n_ivp] - ivp).max() / np.abs(ivp).max())
    axis_steps = 2 * params.substeps * n_fast / t_fast
    per_period_ours = t_fast / n_fast
    per_period_ivp = t_ivp / n_ivp
    t0 = time.perf_counter()
    amps = np.logspace(-12, -7, 4 if quick else 20)
    sweep('paper', amplitudes=amps)
    t_sweep = time.perf_counter() - t0
    return dict(axis_steps_per_s=axis_steps, substeps_per_period=params.substeps,
                speedup_vs_solve_ivp=per_period_ivp / per_period_ours,
                solve_ivp_settings='LSODA rtol 1e-8 atol 1e-14, restarted each period',
                max_relative_difference_vs_solve_ivp=err,
                period_cost_paper=period_cost('paper', n_fast // 2),
                period_cost_lab=period_cost('lab', n_fast // 2),
                sr_sweep_points=len(amps), sr_sweep_wall_s=t_sweep)


def markdown_rows(b: dict) -> list[str]:
    """The section's lines in the bench table (the table's head and its first rows)."""
    return ['| figure | value | target |', '|---|---|---|',
            f'| plant RK4 sub-steps per second, one axis | {b["axis_steps_per_s"]:.3g} | '
            '>= 1e6 |',
            f'| speed-up vs solve_ivp, same equations and input | '
            f'{b["speedup_vs_solve_ivp"]:.0f}x (max rel. difference '
            f'{b["max_relative_difference_vs_solve_ivp"]:.1e}) | >= 50x |',
            f'| one 1 kHz period, both axes, paper: p50 / p99 / max [us] | '
            f'{b["period_cost_paper"]["p50_us"]:.1f} / {b["period_cost_paper"]["p99_us"]:.1f}'
            f' / {b["period_cost_paper"]["max_us"]:.1f} | <= 50 |',
            f'| one 1 kHz period, both axes, lab: p50 / p99 / max [us] | '
            f'{b["period_cost_lab"]["p50_us"]:.1f} / {b["period_cost_lab"]["p99_us"]:.1f}'
            f' / {b["period_cost_lab"]["max_us"]:.1f} | <= 50 |',
            f'| sr-sweep, {b["sr_sweep_points"]} points (+ undithered), wall time | '
            f'{b["sr_sweep_wall_s"]:.1f} s | seconds |']
