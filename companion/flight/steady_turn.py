"""The longitudinal trim of a steady coordinated level turn, for the wings-level longitudinal MPC.

Why (docs/autopilot.md, "Turns"): the longitudinal MPC's model is the linear model's u, w, q,
theta, h rows about wings-level trim (eq. 3.1, x' = A x + B u + G w). In a coordinated level turn
at bank phi and airspeed V the heading turns at psi' = g tan(phi) / V, and the body rates are

    p = -psi' sin(theta),   q = psi' sin(phi) cos(theta),   r = psi' cos(phi) cos(theta):

a steady pitch rate q that does not pitch the nose (theta' = q cos(phi) - r sin(phi) = 0), while
the wings-level rows read it as theta' = q, the nose rising at 4.8 deg/s at 25 deg of bank. Two
terms of the nonlinear rows are missing from them too: the gravity of the w row, g cos(theta)
cos(phi) instead of g cos(theta), and the altitude rate's -w cos(phi) cos(theta) instead of
-w cos(theta). The turn then needs more lift (the normal specific force g / cos(phi)), thus
more angle of attack and up elevator, that the law only finds through its altitude error and
integrator: on the default mission the aircraft lost 1.2-1.7 m in each turn.

So the longitudinal law is given deviations from the steady turn instead of from wings-level
trim: the steady turn (dw, dq, dtheta, d delta_e, d delta_t) solves the linear model's u, w,
q and h rows at rest (u' = w' = q' = h' = 0, airspeed held: du = 0), with q, r, p the turn's
rates and the two missing bank terms added,

    0 = A_rows,(w, theta) [dw, dtheta] + B_rows,(delta_e, delta_t) [d delta_e, d delta_t]
        + A_rows,q q_t + A_rows,r r_t + A_rows,p p_t
        + e_w g cos(theta_0) (cos(phi) - 1) + e_h w_0 cos(theta_0) (1 - cos(phi)),

linear in (q_t, r_t, p_t, 1 - cos(phi)): one 4x4 solve when built, 16 products a step. At
wings level every offset is zero (and second order in phi near it: the AHRS's roll noise does
not reach the law).
"""
from __future__ import annotations

import math

import numpy as np

GRAVITY = 9.80665
#: the rows solved at rest, the unknowns' state columns, and the turn's terms (as ``_z``)
_ROWS = ("u", "w", "q", "h")
_UNKNOWN_STATES = ("w", "theta")
_RATES = ("q", "r", "p")


class SteadyTurn:
    """Offsets of the steady coordinated level turn from wings-level trim, for the
    longitudinal MPC: [dw (m/s), dq (rad/s), dtheta (rad), d delta_e (rad), d delta_t]; built
    from a ``contract.linear_model.LinearModel`` (continuous-time A, B) whose longitudinal
    inputs are ``inputs``. The bank is clipped to +-``bank_limit`` (rad): the law commands no
    steadier turn; beyond it a gust rolls the aircraft, no turn to trim for."""

    def __init__(self, model, inputs=("delta_e", "delta_t"),
                 bank_limit: float = math.radians(35)) -> None:
        states, names = list(model.states), list(model.inputs)
        A, B = np.asarray(model.A, dtype=float), np.asarray(model.B, dtype=float)
        rows = [states.index(n) for n in _ROWS]
        M = np.hstack([A[np.ix_(rows, [states.index(n) for n in _UNKNOWN_STATES])],
                       B[np.ix_(rows, [names.index(n) for n in inputs])]])
        t = model.trim
        theta0 = float(t["theta"])
        bank_terms = np.zeros(len(rows))
        # the missing terms times (1 - cos(phi)): w row's gravity, h row's -w cos(phi)
        bank_terms[_ROWS.index("w")] = -GRAVITY * math.cos(theta0)
        bank_terms[_ROWS.index("h")] = float(t["w"]) * math.cos(theta0)
        terms = np.column_stack([A[rows, states.index(n)] for n in _RATES] + [bank_terms])
        #: the unknowns [dw, dtheta, d delta_e, d delta_t] = K [q_t, r_t, p_t, 1 - cos(phi)]
        self._K = [[float(v) for v in row] for row in -np.linalg.solve(M, terms)]
        self._cos_theta0, self._sin_theta0 = math.cos(theta0), math.sin(theta0)
        self.bank_limit = float(bank_limit)

    def offsets(self, phi: float, airspeed: float) -> list[float]:
        """[dw, dq, dtheta, d delta_e, d delta_t] of the steady level turn at bank ``phi``
        (rad, clipped to the bank limit) and ``airspeed`` (m/s, air-relative; at least 10)."""
        if not math.isfinite(phi) or not math.isfinite(airspeed):
            return [0.0, 0.0, 0.0, 0.0, 0.0]
        phi = max(-self.bank_limit, min(self.bank_limit, phi))
        c, s = math.cos(phi), math.sin(phi)
        rate = GRAVITY * s / (c * max(airspeed, 10.0))          # psi', rad/s
        z = (rate * s * self._cos_theta0, rate * c * self._cos_theta0,
             -rate * self._sin_theta0, 1.0 - c)
        dw, dtheta, d_e, d_t = (k0 * z[0] + k1 * z[1] + k2 * z[2] + k3 * z[3]
                                for k0, k1, k2, k3 in self._K)
        return [dw, z[0], dtheta, d_e, d_t]
