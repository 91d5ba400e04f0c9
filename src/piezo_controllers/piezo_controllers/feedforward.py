"""Inverse-Dahl feedforward, spec section 2, eq. (4).

    u_ff = (M r'' + D r' + K r + F_h_hat) / T

with the controller's own model (the hats, default Table I) and the Dahl state of eqs
(2)-(3) driven by the reference path r, not by the measured x. The plant holds u for one
period, so by default (4) is averaged over the coming period [t_k, t_k + Ts] with Simpson's
rule on the reference at t_k, t_k + Ts/2 and t_k + Ts (``evaluation='mean'``); the seed's
``evaluation='start'`` samples it at t_k (a half-period delay through the hold).
"""
from __future__ import annotations

import numpy as np

from piezo_stage_sim.dahl import dahl_advance, hysteresis_force
from piezo_stage_sim.model import AxisParams, DAHL_FORMS

EVALUATIONS = ('mean', 'start')
SIMPSON = np.array([1.0, 4.0, 1.0]) / 6.0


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
        self._p = [m.as_array() for m in self.models]
        self.literal = dahl_form == 'literal'
        self.evaluation = evaluation
        self.reset()

    def set_models(self, model_x: AxisParams, model_y: AxisParams) -> None:
        """Replace the model parameters (the Dahl state is kept)."""
        self.models = (model_x, model_y)
        self._p = [m.as_array() for m in self.models]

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
        u = np.empty(2)
        for i in range(2):
            p = self._p[i]
            q1, q2 = self.q[i]
            n_nodes = 3 if self.evaluation == 'mean' else 1
            f_h = np.empty(n_nodes)
            last = self.r_last[i]
            for j in range(n_nodes):
                q1, q2 = dahl_advance(q1, q2, r[j, i] - last, p, self.literal)
                last = r[j, i]
                f_h[j] = hysteresis_force(q1, q2, rd[j, i], p)
            mech = p[0] * rdd[:n_nodes, i] + p[1] * rd[:n_nodes, i] + p[2] * r[:n_nodes, i]
            total = mech + f_h
            force = float(SIMPSON @ total) if n_nodes == 3 else float(total[0])
            u[i] = force / p[3]
            self.q[i] = (q1, q2)
            self.r_last[i] = last
            self.f_h[i] = f_h[0]
        return u
