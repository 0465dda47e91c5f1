"""The longitudinal trim of a steady coordinated level turn, for the wings-level longitudinal MPC.

Why (docs/autopilot.md, "Turns"): the longitudinal MPC's model is the linear model's u, w, q,
theta, h rows about wings-level trim (eq. 3.1, x' = A x + B u + G w). In a coordinated level turn
at bank phi and airspeed V the heading turns at psi' = g tan(phi) / V, and the body rates are

    p = -psi' sin(theta),   q = psi' sin(phi) cos(theta),   r = psi' cos(phi) cos(theta):

a steady pitch rate q that does not pitch the nose (theta' = q cos(phi) - r sin(phi) = 0), while
the wings-level rows read it as theta' = q, the nose rising at 4.8 deg/s at 25 deg of bank. Two
terms of the nonlinear rows are missing from them too: the gravity of the w row, g cos(theta)
cos(phi) instead of g cos(theta), and the altitude rate's -w cos(phi) cos(theta) instead of
-w cos(theta). The turn needs more lift (the normal specific force g / cos(phi)), so more angle
of attack and up elevator, which the law found only through its altitude error and integrator:
on the default mission the aircraft lost 1.2-1.7 m in each turn.

So the longitudinal law is given deviations from the steady turn: w_a - dw and q - q_t as its
states, its inputs plus (d delta_e, d delta_t), and the climb rate the wings-level e_h row
then misses, ds, added to its vertical-rate disturbance s. (dw, d delta_e, d delta_t) solve the
u, w and q rows at rest (u' = w' = q' = 0) with du = 0 (airspeed held) and dtheta = 0 (the pitch
the law finds itself, so that its pitch limit stays on the true pitch), the turn's rates and the
w row's missing gravity in:

    0 = A_rows,w dw + B_rows,(delta_e, delta_t) [d delta_e, d delta_t]
        + A_rows,q q_t + A_rows,r r_t + A_rows,p p_t + e_w g cos(theta_0) (cos(phi) - 1),
    ds = A_h,w dw + A_h,q q_t + A_h,r r_t + A_h,p p_t + (w_0 + dw) cos(theta_0) (1 - cos(phi)),

linear in (q_t, r_t, p_t, 1 - cos(phi)) but for ds's last product: one 3x3 solve when built,
about 20 products a step. At
wings level every offset is zero. The offsets are not even in the bank: the yaw rate's pitching
moment (A_q,r = 0.95 1/s on the shipped model) changes sign with the turn.
"""
from __future__ import annotations

import math

import numpy as np

GRAVITY = 9.80665
#: the rows solved at rest (the unknowns dw, d delta_e, d delta_t) and the turn's rate columns
_ROWS = ("u", "w", "q")
_RATES = ("q", "r", "p")


class SteadyTurn:
    """Offsets of the steady coordinated level turn from wings-level trim, for the
    longitudinal MPC: [dw (m/s), dq (rad/s), ds (m/s), d delta_e (rad), d delta_t]; built from
    a ``contract.linear_model.LinearModel`` (continuous-time A, B) whose longitudinal inputs
    are ``inputs``. The bank is clipped to +-``bank_limit`` (rad), the steepest turn the law
    commands."""

    def __init__(self, model, inputs=("delta_e", "delta_t"),
                 bank_limit: float = math.radians(35)) -> None:
        states, names = list(model.states), list(model.inputs)
        A, B = np.asarray(model.A, dtype=float), np.asarray(model.B, dtype=float)
        rows, h, w = [states.index(n) for n in _ROWS], states.index("h"), states.index("w")
        M = np.column_stack([A[rows, w]] + [B[rows, names.index(n)] for n in inputs])
        t = model.trim
        cos_theta0 = math.cos(float(t["theta"]))
        # the terms times (q_t, r_t, p_t, 1 - cos(phi)) in the rows solved at rest: the rates'
        # columns, and the w row's missing gravity
        gravity = np.zeros(len(rows))
        gravity[_ROWS.index("w")] = -GRAVITY * cos_theta0
        terms = np.column_stack([A[rows, states.index(n)] for n in _RATES] + [gravity])
        K = -np.linalg.solve(M, terms)                 # [dw, d_e, d_t] per term
        # ds per term: the h row's rate columns, its missing -w cos(phi) cos(theta), the dw
        h_terms = np.array([A[h, states.index(n)] for n in _RATES]
                           + [float(t["w"]) * cos_theta0]) + A[h, w] * K[0]
        #: [dw, ds, d delta_e, d delta_t] = K [q_t, r_t, p_t, 1 - cos(phi)], K by rows, flat
        #: (plain floats: the control step's arithmetic)
        self._K = tuple(float(v) for row in (K[0], h_terms, K[1], K[2]) for v in row)
        self._cos_theta0, self._sin_theta0 = cos_theta0, math.sin(float(t["theta"]))
        self.bank_limit = float(bank_limit)

    def offsets(self, phi: float, airspeed: float) -> list[float]:
        """[dw, dq, ds, d delta_e, d delta_t] of the steady level turn at bank ``phi`` (rad,
        clipped to the bank limit) and ``airspeed`` (m/s, air-relative; at least 10)."""
        if not (math.isfinite(phi) and math.isfinite(airspeed)):
            return [0.0, 0.0, 0.0, 0.0, 0.0]
        phi = max(-self.bank_limit, min(self.bank_limit, phi))
        c, s = math.cos(phi), math.sin(phi)
        rate = GRAVITY * s / (c * max(airspeed, 10.0))          # psi', rad/s
        ct = self._cos_theta0
        z0, z1, z2, z3 = rate * s * ct, rate * c * ct, -rate * self._sin_theta0, 1.0 - c
        w0, w1, w2, w3, s0, s1, s2, s3, e0, e1, e2, e3, t0, t1, t2, t3 = self._K
        dw = w0 * z0 + w1 * z1 + w2 * z2 + w3 * z3
        # ds: with the h row's -w cos(phi) cos(theta) at w_0 + dw, not only at w_0
        return [dw, z0, s0 * z0 + s1 * z1 + s2 * z2 + s3 * z3 + dw * ct * z3,
                e0 * z0 + e1 * z1 + e2 * z2 + e3 * z3, t0 * z0 + t1 * z1 + t2 * z2 + t3 * z3]
