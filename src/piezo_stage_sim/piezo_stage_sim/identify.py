"""Identify the stage model from applied voltages and measured positions (ROS-free).

Per axis the model is eqs (1)-(3): ``M x'' + D x' + K x + b1 q1 = T u`` with the Dahl state q
driven by the path of x with gain u_p. Dividing by T and writing q = u_p q~ shows that the data
fix only six combinations per axis (:data:`COMBOS`)::

    M/T, D/T, K/T [V s^2/m, V s/m, V/m],  b1 u_p / T [V],  a1 [1/m],  a2 [1/m^2]

An overall scale (T, and u_p against b1) moves no measurement: it is fixed at the reference
model's value (Table I) and reported as such. b0 is fixed at the reference's (Table I: 0). The
measured positions are ``[x_m, y_m] = [[1, e_xy], [e_yx, 1]] [x, y]`` (spec section 1), so the
sensor's two cross-couplings are fitted too.

The forward model is the project's plant: the RK4 kernel of :mod:`piezo_stage_sim.dahl` with
the stage's sub-steps, each recorded voltage held over its period, from rest (x = 0, V = 0).
Fit: per axis a global search (``scipy.optimize.differential_evolution`` over the log of each
combination, within a factor of the reference) on the axis's own measurement, then one joint
``least_squares`` refinement of both axes and both couplings; uncertainties from its Jacobian
(1 sigma, residuals taken as white: optimistic when the model misses something).

``workers`` is handed to differential_evolution as it is: 1 (serial), an int (local processes)
or any map-like callable (``workers(func, iterable)``); the cost function is module level and
takes plain arrays, so it pickles.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
import time
from typing import Any, Callable

import numba
import numpy as np

from .dahl import rk4_axis
from .model import AxisParams

COMBOS = ('M_over_T', 'D_over_T', 'K_over_T', 'b1_up_over_T', 'a1', 'a2')
"""The identifiable combinations of one axis, in the fit's order."""
COMBO_UNITS = ('V s^2/m', 'V s/m', 'V/m', 'V', '1/m', '1/m^2')
FIXED = ('T', 'u_p', 'b0')
"""Parameters held at the reference's value (see the module docstring)."""
MIN_PERIODS = 2000
"""Shortest record that is identified: 2 s at 1 kHz."""
MIN_MOTION_M = 1e-6
"""Each axis must move at least this much peak to peak."""
SATURATED_FRACTION = 0.01
"""A record whose voltage sits at a limit, or whose sensor at its range, for more than this
fraction of the periods is refused as saturated."""
DE_SUBSTEP = 1.8e-4
"""RK4 sub-step of the global search's simulations [s] (below the 1.9e-4 s stability limit):
coarser than the stage's, for speed; the refinement uses the stage's own."""
RELATIVE_SIGMA_LIMIT = 0.05
"""A fit whose combination has a relative 1-sigma uncertainty above this is ill-conditioned."""


class IdentificationError(ValueError):
    """A record that cannot be identified, or a fit that did not hold: one line why."""


@dataclass(frozen=True)
class Record:
    """One recording: the voltage applied over each period and the measurement at its start.

    Attributes
    ----------
    u : (n, 2) voltage held over [t_k, t_k + Ts) [V]
    y : (n, 2) measured position at t_k, before u_k acts [m]
    period : Ts [s]
    name : where it came from (for messages)
    """

    u: np.ndarray
    y: np.ndarray
    period: float
    name: str = 'record'


@dataclass(frozen=True)
class Limits:
    """What the recording hardware could do: voltage range [V] and sensor range +- [m]."""

    u_min: float = -100.0
    u_max: float = 100.0
    sensor_range: float = 150e-6


def combos(p: AxisParams) -> np.ndarray:
    """Return the identifiable combinations of ``p`` (order :data:`COMBOS`)."""
    return np.array([p.M / p.T, p.D / p.T, p.K / p.T, p.b1 * p.u_p / p.T, p.a1, p.a2])


def axis_from_combos(c, reference: AxisParams = AxisParams()) -> AxisParams:
    """The AxisParams with combinations ``c`` and T, u_p, b0 of ``reference``."""
    t, up = reference.T, reference.u_p
    return replace(reference, M=c[0] * t, D=c[1] * t, K=c[2] * t, b1=c[3] * t / up,
                   a1=c[4], a2=c[5])


@numba.njit(cache=True, nogil=True)
def _simulate(u: np.ndarray, p: np.ndarray, literal: bool, dt: float,
              n_sub: int) -> np.ndarray:
    """Positions at each period start of one axis from rest, ``u[k]`` held over period k."""
    s = np.zeros(4)
    x = np.empty(u.shape[0])
    for k in range(u.shape[0]):
        x[k] = s[0]
        rk4_axis(s, u[k], 0.0, p, literal, dt, n_sub)
    return x


def simulate_axis(u: np.ndarray, p: AxisParams | np.ndarray, period: float,
                  max_substep: float = 1e-4, literal: bool = False) -> np.ndarray:
    """True position [m] at each period start for voltages ``u`` (n,) [V], from rest: what
    :class:`piezo_stage_sim.stage.DahlStage` computes (same kernel, same sub-steps)."""
    n_sub = max(1, math.ceil(period / max_substep - 1e-9))
    arr = p.as_array() if isinstance(p, AxisParams) else np.asarray(p, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        return np.full(len(u), np.nan)
    return _simulate(np.ascontiguousarray(u, dtype=np.float64), arr, literal, period / n_sub,
                     n_sub)


def check_record(rec: Record, limits: Limits = Limits()) -> None:
    """Raise IdentificationError naming what makes ``rec`` unusable."""
    u, y = np.asarray(rec.u), np.asarray(rec.y)
    if u.ndim != 2 or u.shape[1] != 2 or u.shape != y.shape:
        raise IdentificationError(f'{rec.name}: need (n, 2) voltages and positions, got '
                                  f'{u.shape} and {y.shape}')
    if not (math.isfinite(rec.period) and rec.period > 0):
        raise IdentificationError(f'{rec.name}: command period must be > 0')
    n = len(u)
    if n < MIN_PERIODS:
        raise IdentificationError(f'{rec.name}: too short: {n} periods '
                                  f'({n * rec.period:.3g} s), need at least {MIN_PERIODS}')
    for label, a in (('applied_command', u), ('state', y)):
        bad = ~np.isfinite(a)
        if bad.any():
            k = int(np.argwhere(bad)[0][0])
            raise IdentificationError(f'{rec.name}: {int(bad.sum())} non-finite values in '
                                      f'{label} (first at period {k})')
    at_limit = (u <= limits.u_min + 1e-9) | (u >= limits.u_max - 1e-9)
    at_range = np.abs(y) >= limits.sensor_range * (1 - 1e-6)
    for label, m in (('voltage at its limit', at_limit), ('sensor at its range', at_range)):
        frac = m.any(axis=1).mean()
        if frac > SATURATED_FRACTION:
            raise IdentificationError(f'{rec.name}: saturated: {label} in {100 * frac:.1f} % '
                                      f'of the periods')
    for i, axis in enumerate('xy'):
        if np.ptp(y[:, i]) < MIN_MOTION_M or np.ptp(u[:, i]) == 0.0:
            raise IdentificationError(f'{rec.name}: axis {axis} is not excited (moves '
                                      f'{np.ptp(y[:, i]):.3g} m peak to peak)')


def axis_cost(theta: np.ndarray, axis: int, center: np.ndarray, reference: np.ndarray,
              data: tuple) -> float:
    """Normalised mean square output error of one axis for log-factors ``theta`` of its
    combinations (the global search's objective; module level and plain data: picklable).

    ``data`` is a tuple of (u, y, period, max_substep, literal) per record; the other axis's
    coupling into this one is solved in closed form against its measurement.
    """
    p = _axis_array(center * np.exp(theta), reference)
    total, count = 0.0, 0
    for u, y, period, max_substep, literal in data:
        x = simulate_axis(u[:, axis], p, period, max_substep, literal)
        e = y[:, axis] - x
        other = y[:, 1 - axis]
        denom = float(other @ other)
        if denom > 0.0:
            e = e - (float(e @ other) / denom) * other
        total += float(e @ e) / max(float(y[:, axis] @ y[:, axis]), 1e-300)
        count += 1
    return total / count if math.isfinite(total) else 1e30


def _axis_array(c: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Kernel parameter vector [M, D, K, T, a1, a2, b1, b0, u_p] from combinations ``c``."""
    t, up = reference[3], reference[8]
    return np.array([c[0] * t, c[1] * t, c[2] * t, t, c[4], c[5], c[3] * t / up,
                     reference[7], up])


@dataclass
class Fit:
    """Result of :func:`identify`.

    Attributes
    ----------
    axes : identified AxisParams of x and y (T, u_p, b0 of the reference)
    combos, sigma : per axis name, combination -> value and 1-sigma uncertainty
    coupling, coupling_sigma : {'e_xy': ..., 'e_yx': ...}
    residual_rms : per axis, RMS of measured minus fitted position [m]
    status : 'ok' or 'ill-conditioned'; ``problems`` says why
    """

    axes: dict
    combos: dict
    sigma: dict
    coupling: dict
    coupling_sigma: dict
    residual_rms: dict
    signal_rms: dict
    status: str
    problems: list
    evaluations: dict
    wall_time_s: float
    condition_number: float
    reference: AxisParams
    search_factor: float
    details: dict = field(default_factory=dict)


def _predict(data, arrays, coupling) -> list[np.ndarray]:
    """Predicted measurements of every record for kernel parameters ``arrays`` (x, y)."""
    out = []
    c = np.array([[1.0, coupling[0]], [coupling[1], 1.0]])
    for u, _, period, max_substep, literal in data:
        pos = np.column_stack([simulate_axis(u[:, i], arrays[i], period, max_substep, literal)
                               for i in range(2)])
        out.append(pos @ c.T)
    return out


def identify(records: list[Record], reference: AxisParams = AxisParams(),
             search_factor: float = 2.0, popsize: int = 8, maxiter: int = 20,
             seed: int = 1, workers: int | Callable = 1, max_substep: float = 1e-4,
             dahl_form: str = 'path', limits: Limits = Limits(),
             say: Callable[[str], None] | None = None) -> Fit:
    """Fit both axes' combinations and the sensor's couplings to ``records``.

    Parameters
    ----------
    records : recordings from rest (each checked by :func:`check_record`)
    reference : model whose combinations centre the search box, and whose T, u_p, b0 are kept
    search_factor : the global search looks within [c / f, c f] of each reference
        combination c
    popsize, maxiter, seed : differential_evolution's budget and seed
    workers : differential_evolution's ``workers``: 1, an int, or a map-like callable
    """
    t0 = time.perf_counter()
    if not records:
        raise IdentificationError('no records to identify')
    if not search_factor > 1.0:
        raise IdentificationError('search_factor must be > 1')
    for rec in records:
        check_record(rec, limits)
    from scipy.optimize import differential_evolution, least_squares
    literal = dahl_form == 'literal'
    data = tuple((np.ascontiguousarray(r.u, dtype=np.float64),
                  np.ascontiguousarray(r.y, dtype=np.float64), float(r.period),
                  float(max_substep), literal) for r in records)
    coarse = tuple(d[:3] + (max(DE_SUBSTEP, max_substep), literal) for d in data)
    ref = reference.as_array()
    center = combos(reference)
    bound = math.log(search_factor)
    bounds = [(-bound, bound)] * len(COMBOS)
    thetas, evaluations = [], {}
    for axis, name in enumerate('xy'):
        res = differential_evolution(
            axis_cost, bounds, args=(axis, center, ref, coarse), popsize=popsize,
            maxiter=maxiter, seed=seed + axis, tol=1e-8, polish=False, init='sobol',
            workers=workers, updating='immediate' if workers == 1 else 'deferred')
        thetas.append(res.x)
        evaluations[f'de_{name}'] = int(res.nfev)
        if say:
            say(f'identify: global search {name}: cost {res.fun:.3g} after {res.nfev} '
                'evaluations')
    # couplings against the fitted positions, then the joint refinement
    arrays = [_axis_array(center * np.exp(th), ref) for th in thetas]
    coupling = _coupling_estimate(data, arrays)
    x0 = np.concatenate([thetas[0], thetas[1], coupling])
    scale = [np.sqrt(np.mean(np.concatenate([d[1][:, i] for d in data]) ** 2)) for i in (0, 1)]

    def unpack(z):
        return ([_axis_array(center * np.exp(z[0:6]), ref),
                 _axis_array(center * np.exp(z[6:12]), ref)], z[12:14])

    def residual(z):
        arr, cpl = unpack(z)
        pred = _predict(data, arr, cpl)
        return np.concatenate([((d[1] - p) / scale).ravel() for d, p in zip(data, pred)])

    def jacobian(z):
        # each combination moves one axis's simulation only: 12 one-axis simulations
        arr, cpl = unpack(z)
        base = [np.column_stack([simulate_axis(d[0][:, i], arr[i], *d[2:]) for i in (0, 1)])
                for d in data]
        cm = np.array([[1.0, cpl[0]], [cpl[1], 1.0]])
        cols = []
        for j in range(14):
            parts = []
            if j < 12:
                axis, h = j // 6, 1e-7
                zz = z.copy()
                zz[j] += h
                pa = unpack(zz)[0][axis]
                for d, b in zip(data, base):
                    dpos = np.zeros_like(b)
                    dpos[:, axis] = (simulate_axis(d[0][:, axis], pa, *d[2:]) - b[:, axis]) / h
                    parts.append((-(dpos @ cm.T) / scale).ravel())
            else:
                i = j - 12  # e_xy adds e_xy y to x_m; e_yx adds e_yx x to y_m
                for b in base:
                    dm = np.zeros_like(b)
                    dm[:, i] = b[:, 1 - i]
                    parts.append((-dm / scale).ravel())
            cols.append(np.concatenate(parts))
        return np.column_stack(cols)

    lo = np.concatenate([[-bound] * 12, [-0.5, -0.5]])
    hi = -lo
    ls = least_squares(residual, np.clip(x0, lo + 1e-12, hi - 1e-12), bounds=(lo, hi),
                       jac=jacobian, x_scale='jac', method='trf', xtol=1e-12, ftol=1e-12,
                       gtol=1e-12, max_nfev=200)
    evaluations['least_squares'] = int(ls.nfev)
    evaluations['least_squares_jacobians'] = int(ls.njev or 0)
    arr, cpl = unpack(ls.x)
    pred = _predict(data, arr, cpl)
    res_m = np.concatenate([d[1] - p for d, p in zip(data, pred)])
    meas = np.concatenate([d[1] for d in data])
    # uncertainties: Jacobian in the physical units (relative for the combinations)
    n, k = ls.fun.size, ls.x.size
    s2 = float(ls.fun @ ls.fun) / max(n - k, 1)
    jac = ls.jac
    problems = []
    try:
        jtj = jac.T @ jac
        cov = np.linalg.inv(jtj) * s2
        cond = float(np.linalg.cond(jtj))
        sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        cond, sig = math.inf, np.full(k, math.inf)
    values = {}
    sigmas = {}
    for i, name in enumerate('xy'):
        c = center * np.exp(ls.x[6 * i:6 * i + 6])
        values[name] = dict(zip(COMBOS, map(float, c)))
        sigmas[name] = dict(zip(COMBOS, map(float, c * sig[6 * i:6 * i + 6])))
        for cname, rel in zip(COMBOS, sig[6 * i:6 * i + 6]):
            if not rel <= RELATIVE_SIGMA_LIMIT:
                problems.append(f'{name}.{cname}: relative uncertainty {rel:.3g} > '
                                f'{RELATIVE_SIGMA_LIMIT:g} (not identifiable from this '
                                'record)')
            lim = abs(ls.x[6 * i + COMBOS.index(cname)])
            if lim > 0.999 * bound:
                problems.append(f'{name}.{cname}: at the edge of the search box (factor '
                                f'{search_factor:g}); widen --search-factor')
    if not ls.success:
        problems.append(f'least_squares did not converge: {ls.message}')
    axes = {name: axis_from_combos(center * np.exp(ls.x[6 * i:6 * i + 6]), reference)
            for i, name in enumerate('xy')}
    return Fit(axes=axes, combos=values, sigma=sigmas,
               coupling={'e_xy': float(cpl[0]), 'e_yx': float(cpl[1])},
               coupling_sigma={'e_xy': float(sig[12]), 'e_yx': float(sig[13])},
               residual_rms={n_: float(np.sqrt(np.mean(res_m[:, i] ** 2)))
                             for i, n_ in enumerate('xy')},
               signal_rms={n_: float(np.sqrt(np.mean(meas[:, i] ** 2)))
                           for i, n_ in enumerate('xy')},
               status='ill-conditioned' if problems else 'ok', problems=problems,
               evaluations=evaluations, wall_time_s=time.perf_counter() - t0,
               condition_number=cond, reference=reference, search_factor=search_factor,
               details=dict(least_squares_message=str(ls.message),
                            residual_sigma_scaled=math.sqrt(s2)))


def _coupling_estimate(data, arrays) -> np.ndarray:
    """e_xy, e_yx by linear least squares against the simulated positions."""
    num = np.zeros(2)
    den = np.zeros(2)
    for u, y, period, max_substep, literal in data:
        pos = np.column_stack([simulate_axis(u[:, i], arrays[i], period, max_substep, literal)
                               for i in range(2)])
        for i in range(2):
            other = pos[:, 1 - i]
            num[i] += float((y[:, i] - pos[:, i]) @ other)
            den[i] += float(other @ other)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def fit_summary(fit: Fit, truth: dict[str, AxisParams] | None = None) -> dict[str, Any]:
    """Plain-data summary (fit.json's core); with ``truth``, each combination's error."""
    out: dict[str, Any] = dict(status=fit.status, problems=fit.problems,
                               identifiable=list(COMBOS),
                               units=dict(zip(COMBOS, COMBO_UNITS)),
                               fixed={k: float(getattr(fit.reference, k)) for k in FIXED},
                               fixed_why='T (force per volt) and u_p scale mass, damping, '
                               'stiffness and hysteresis gain together: no measurement '
                               'separates them, so they keep the reference value and only '
                               'the combinations are identified; b0 is held at the reference',
                               search_factor=fit.search_factor, axes={},
                               coupling={k: dict(value=v, sigma=fit.coupling_sigma[k])
                                         for k, v in fit.coupling.items()},
                               residual_rms_nm={k: v * 1e9 for k, v in fit.residual_rms.items()},
                               signal_rms_um={k: v * 1e6 for k, v in fit.signal_rms.items()},
                               evaluations=fit.evaluations, wall_time_s=fit.wall_time_s,
                               condition_number=fit.condition_number, details=fit.details)
    for name in 'xy':
        axis = {}
        for c in COMBOS:
            entry = dict(value=fit.combos[name][c], sigma=fit.sigma[name][c])
            if truth is not None:
                true = combos(truth[name])[COMBOS.index(c)]
                entry['true'] = float(true)
                entry['error_pct'] = float(100 * (entry['value'] - true) / true)
            axis[c] = entry
        p = fit.axes[name]
        axis['parameters'] = {f: float(getattr(p, f)) for f in
                              ('M', 'D', 'K', 'T', 'a1', 'a2', 'b1', 'b0', 'u_p')}
        out['axes'][name] = axis
    return out
