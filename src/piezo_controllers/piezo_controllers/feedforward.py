"""Inverse-Dahl feedforward, spec section 2, eq. (4).

    u_ff = (M r'' + D r' + K r + F_h_hat) / T

with the controller's own model (the hats, default Table I) and the Dahl state of eqs
(2)-(3) driven by the reference path r, not by the measured x. The plant holds u for one
period, so by default (4) is averaged over the coming period [t_k, t_k + Ts] with Simpson's
rule on the reference at t_k, t_k + Ts/2 and t_k + Ts (``evaluation='mean'``); the seed's
``evaluation='start'`` samples it at t_k (a half-period delay through the hold).

:meth:`InverseDahlFeedforward.steps` computes a block of consecutive periods in one compiled
call (the node's bursts); :meth:`~InverseDahlFeedforward.step` is a block of one, so the
batch loop and the node compute the same numbers.
"""
from __future__ import annotations

import numba
import numpy as np

from piezo_stage_sim.dahl import dahl_advance, hysteresis_force
from piezo_stage_sim.model import AxisParams, DAHL_FORMS

EVALUATIONS = ('mean', 'start')
SIMPSON = np.array([1.0, 4.0, 1.0]) / 6.0


@numba.njit(cache=True, fastmath=False)
def feedforward_periods(r, rd, rdd, params, q, r_last, f_h, mean, literal, u):
    """Eq. (4) for B consecutive periods, both axes, in order.

    ``r``, ``rd``, ``rdd``: (B, 3, 2), the reference with dither at each period's start,
    middle and end; ``params``: (2, 9) (``AxisParams.as_array`` per axis); the Dahl state
    ``q`` (2, 2), ``r_last`` (2,) and ``f_h`` (2,) are advanced in place; ``u``: (B, 2) out
    [V]. ``mean``: Simpson over the three nodes; otherwise the start node only."""
    n_nodes = 3 if mean else 1
    s0, s1, s2 = SIMPSON[0], SIMPSON[1], SIMPSON[2]
    for b in range(r.shape[0]):
        for i in range(2):
            p = params[i]
            q1, q2 = q[i, 0], q[i, 1]
            last = r_last[i]
            t0 = t1 = t2 = f0 = 0.0  # the total force at each node [N]; F_h at the first
            for j in range(n_nodes):
                q1, q2 = dahl_advance(q1, q2, r[b, j, i] - last, p, literal)
                last = r[b, j, i]
                fh = hysteresis_force(q1, q2, rd[b, j, i], p)
                total = p[0] * rdd[b, j, i] + p[1] * rd[b, j, i] + p[2] * r[b, j, i] + fh
                if j == 0:
                    f0, t0 = fh, total
                elif j == 1:
                    t1 = total
                else:
                    t2 = total
            force = s0 * t0 + s1 * t1 + s2 * t2 if mean else t0
            u[b, i] = force / p[3]
            q[i, 0], q[i, 1] = q1, q2
            r_last[i] = last
            f_h[i] = f0


class InverseDahlFeedforward:
    """Feedforward voltage for both axes, one command period per :meth:`step`.

    Parameters
    ----------
    model_x, model_y : AxisParams
        The controller's model of each axis.
    dahl_form : 'path' or 'literal'
    evaluation : 'mean' (Simpson over the coming period) or 'start'
    """

    def __init__(self, model_x: AxisParams = AxisParams(), model_y: AxisParams = AxisParams(),
                 dahl_form: str = 'path', evaluation: str = 'mean') -> None:
        if dahl_form not in DAHL_FORMS:
            raise ValueError(f'dahl_form must be one of {DAHL_FORMS}, got {dahl_form!r}')
        if evaluation not in EVALUATIONS:
            raise ValueError(f'evaluation must be one of {EVALUATIONS}, got {evaluation!r}')
        self.models = (model_x, model_y)
        self._p = np.array([m.as_array() for m in self.models])
        self.literal = dahl_form == 'literal'
        self.evaluation = evaluation
        self.reset()

    def set_models(self, model_x: AxisParams, model_y: AxisParams) -> None:
        """Replace the model parameters (the Dahl state is kept)."""
        self.models = (model_x, model_y)
        self._p = np.array([m.as_array() for m in self.models])

    def reset(self) -> None:
        """Dahl state V = 0 at reference position 0."""
        self.q = np.zeros((2, 2))
        self.r_last = np.zeros(2)
        self.f_h = np.zeros(2)

    def step(self, r: np.ndarray, rd: np.ndarray, rdd: np.ndarray) -> np.ndarray:
        """Return u_ff [V] for the coming period.

        Parameters
        ----------
        r, rd, rdd : arrays of shape (3, 2)
            Reference (with dither) [m], r' [m/s] and r'' [m/s^2] at t_k, t_k + Ts/2 and
            t_k + Ts (rows) for x and y (columns). With ``evaluation='start'`` only row 0
            is used for the mechanics, and the Dahl state is advanced to row 0 only.
        """
        return self.steps(r[None], rd[None], rdd[None])[0]

    def steps(self, r: np.ndarray, rd: np.ndarray, rdd: np.ndarray) -> np.ndarray:
        """Return u_ff [V], shape (B, 2), for B consecutive periods: ``r``, ``rd``,
        ``rdd`` of shape (B, 3, 2), each period's rows as in :meth:`step`."""
        u = np.empty((r.shape[0], 2))
        feedforward_periods(np.ascontiguousarray(r, dtype=np.float64),
                            np.ascontiguousarray(rd, dtype=np.float64),
                            np.ascontiguousarray(rdd, dtype=np.float64), self._p, self.q,
                            self.r_last, self.f_h, self.evaluation == 'mean', self.literal, u)
        return u
