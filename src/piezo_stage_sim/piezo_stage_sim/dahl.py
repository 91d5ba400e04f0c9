"""Equations (1)-(3) of the spec: one axis of the stage with second-order Dahl hysteresis.

The kernels here are compiled with numba (one 1 kHz period of both axes, with its ten RK4
sub-steps, costs about a microsecond; pure Python would cost a few hundred). They take plain
floats and float64 arrays so the same code serves the plant (time domain, driven by the
velocity) and the inverse model (path domain, driven by position increments).

Parameter vector layout (``AxisParams.as_array``): ``[M, D, K, T, a1, a2, b1, b0, u_p]``.
Axis state layout: ``[x, v, q1, q2]`` in m, m/s and the Dahl state's own units.
"""
from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, fastmath=False)
"""The kernels keep the GIL: each runs for about a microsecond, and releasing it on every call
let a process's other threads (a Dask worker's event loop, an rclpy executor beside the stage's
fast loop) take it each time: a sweep point cost 1.3-1.5x more in a Dask worker that way."""


@_jit
def sgn(v: float) -> float:
    """Return the sign of ``v`` with sgn(0) = 0."""
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@_jit
def hysteresis_force(q1: float, q2: float, v: float, p: np.ndarray) -> float:
    """Return F_h = b1 q1 + b0 sgn(v) q2 [N], eq. (3)."""
    return p[6] * q1 + p[7] * sgn(v) * q2


@_jit
def axis_rhs(x: float, v: float, q1: float, q2: float, u: float, f_d: float,
             p: np.ndarray, literal: bool):
    """Return the time derivatives of ``[x, v, q1, q2]`` for voltage ``u`` [V] and
    disturbance force ``f_d`` [N], eqs (1)-(2).

    ``literal`` selects the seed's printed form A_h V x' (with sgn(x') a1); otherwise the
    Bliman-Sorine path form, whose state moves with |x'|.
    """
    a1 = p[4]
    a2 = p[5]
    u_p = p[8]
    if literal:
        dq1 = q2 * v
        dq2 = (-a2 * q1 - sgn(v) * a1 * q2) * v + u_p * v
    else:
        av = abs(v)
        dq1 = q2 * av
        dq2 = (-a2 * q1 - a1 * q2) * av + u_p * v
    f_h = hysteresis_force(q1, q2, v, p)
    dv = (p[3] * u - f_h - f_d - p[1] * v - p[2] * x) / p[0]
    return v, dv, dq1, dq2


@_jit
def rk4_axis(s: np.ndarray, u: float, f_d: float, p: np.ndarray, literal: bool,
             dt: float, n: int) -> None:
    """Advance one axis state ``s = [x, v, q1, q2]`` in place by ``n`` RK4 steps of ``dt``
    with ``u`` and ``f_d`` held."""
    x, v, q1, q2 = s[0], s[1], s[2], s[3]
    h2 = 0.5 * dt
    for _ in range(n):
        k1x, k1v, k1a, k1b = axis_rhs(x, v, q1, q2, u, f_d, p, literal)
        k2x, k2v, k2a, k2b = axis_rhs(x + h2 * k1x, v + h2 * k1v, q1 + h2 * k1a,
                                      q2 + h2 * k1b, u, f_d, p, literal)
        k3x, k3v, k3a, k3b = axis_rhs(x + h2 * k2x, v + h2 * k2v, q1 + h2 * k2a,
                                      q2 + h2 * k2b, u, f_d, p, literal)
        k4x, k4v, k4a, k4b = axis_rhs(x + dt * k3x, v + dt * k3v, q1 + dt * k3a,
                                      q2 + dt * k3b, u, f_d, p, literal)
        c = dt / 6.0
        x += c * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        v += c * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        q1 += c * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        q2 += c * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
    s[0], s[1], s[2], s[3] = x, v, q1, q2


@_jit
def rk4_stage(state: np.ndarray, u: np.ndarray, f_d: np.ndarray, params: np.ndarray,
              literal: bool, dt: float, n: int) -> None:
    """Advance both axes (``state`` of shape (2, 4), ``params`` (2, 9)) in place."""
    for i in range(state.shape[0]):
        rk4_axis(state[i], u[i], f_d[i], params[i], literal, dt, n)


@_jit
def _path_rhs(q1: float, q2: float, direction: float, p: np.ndarray, literal: bool):
    # dq/dx for motion in ``direction`` (+1 or -1): q' = f(q) |x'| + u_p x'  =>  dq/dx.
    a1 = p[4]
    a2 = p[5]
    u_p = p[8]
    if literal:
        return q2, -a2 * q1 - direction * a1 * q2 + u_p
    return q2 * direction, (-a2 * q1 - a1 * q2) * direction + u_p


@_jit
def dahl_advance(q1: float, q2: float, dx: float, p: np.ndarray, literal: bool):
    """Return the Dahl state after the position moves monotonically by ``dx`` [m].

    Eq. (2) is rate independent in both forms, so the state depends on the path of x only:
    this integrates dq/dx with RK4, sub-stepped so that sqrt(a2) |step| <= 0.05.
    """
    if dx == 0.0:
        return q1, q2
    direction = sgn(dx)
    n = max(1, int(math.ceil(abs(dx) * math.sqrt(p[5]) / 0.05)))
    h = dx / n
    h2 = 0.5 * h
    for _ in range(n):
        k1a, k1b = _path_rhs(q1, q2, direction, p, literal)
        k2a, k2b = _path_rhs(q1 + h2 * k1a, q2 + h2 * k1b, direction, p, literal)
        k3a, k3b = _path_rhs(q1 + h2 * k2a, q2 + h2 * k2b, direction, p, literal)
        k4a, k4b = _path_rhs(q1 + h * k3a, q2 + h * k3b, direction, p, literal)
        q1 += h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        q2 += h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
    return q1, q2


def stage_rhs(t: float, y: np.ndarray, u, f_d, params: np.ndarray, literal: bool) -> np.ndarray:
    """Right-hand side for ``scipy.integrate.solve_ivp`` on the flattened (8,) state.

    ``u(t)`` and ``f_d(t)`` are callables returning length-2 arrays. Used as the reference
    solution in tests and benchmarks: the same equations as the compiled plant.
    """
    s = y.reshape(2, 4)
    uu = u(t)
    ff = f_d(t)
    out = np.empty(8)
    for i in range(2):
        out[4 * i:4 * i + 4] = axis_rhs(s[i, 0], s[i, 1], s[i, 2], s[i, 3], float(uu[i]),
                                        float(ff[i]), params[i], literal)
    return out
