"""The air-relative body velocity from air data: the pitot's airspeed and the accelerometers.

Why (docs/autopilot.md, "Turbulence"): ground velocity minus the wind estimate is the
air-relative velocity only as far as the estimate follows the wind. An estimator of the mean
wind (the MHE, the Kalman filter) does not follow MIL-F-8785C turbulence, whose vertical part
alone reaches 5-7 m/s for tens of seconds in the moderate case; in ``missions/windy.toml`` the
MPCs' u_a, w_a, v_a taken that way were wrong by 2.3, 3.2 and 2.5 m/s RMS, more than the true
excursions (w_a 0.9 m/s std), and the MPCs fought gusts they could not see.

The aerodynamic forces see the air-relative velocity at once, and the accelerometers measure
them as the specific force f = F_aero / m (body axes, m/s^2; f_z = -g at rest, level). The
linear model's velocity rows (eq. 3.1 in continuous time, x' = A x + B u + G w) are

    u' = f_x + r v - q w - g sin(theta),   v' = f_y + p w - r u + g cos(theta) sin(phi),
    w' = f_z + q u - p v + g cos(theta) cos(phi),

so the rows of A and B without the kinematic and gravity terms' Jacobians at trim are the
specific force's linearisation in the air-relative deviations (A's aerodynamic rows act on
air-relative velocities: G = -A S there):

    f_y - f_y0 = F_y (dx_a) + B_y du,   f_z - f_z0 = F_z (dx_a) + B_z du.

The forces scale with the dynamic pressure, so the measured specific force (and the rate terms,
damping ~ q_bar rate / V) are first brought to the trim airspeed V0, where the rows hold: the
normal force then gives dw (F_z,w = -2.96 1/s on the shipped model) and the side force dv
(F_y,v = -0.46 1/s), i.e. the flow angles alpha and beta, and the pitot's V_a the speed along
that direction. Measured against truth on the windy scenario's log (seed 7): u_a 0.45, w_a
0.24, v_a 0.64 m/s RMS, w_a 0.23-0.27 in every airspeed bin from 15 to 45 m/s (without the
dynamic-pressure scaling 0.74 at 35 m/s); the pitot's 3 % scale error is most of the u_a
error, the accelerometer's noise (0.23 m/s^2 per 120 Hz sample) through the small side-force
derivative most of the v_a error.
"""
from __future__ import annotations

import math

import numpy as np

#: the states whose columns in the velocity rows are gravity terms, not aerodynamic ones
_GRAVITY_COLUMNS = ("theta", "phi", "psi")


class AirData:
    """Air-relative velocity deviations from trim (du_a, dv_a, dw_a), m/s body axes, from the
    pitot airspeed (m/s, true), the body specific force (m/s^2, FRD, as HIL_SENSOR's
    x/y/zacc) and the state; built from a ``contract.linear_model.LinearModel``, the inputs
    passed in ``input_order``."""

    def __init__(self, model, input_order: tuple[str, ...]) -> None:
        t = model.trim
        states, inputs = list(model.states), list(model.inputs)
        self._u0, self._v0, self._w0 = float(t["u"]), float(t["v"]), float(t["w"])
        g = -float(model.A[states.index("u"), states.index("theta")]) / math.cos(t["theta"])
        self._f0 = {"v": -g * math.cos(t["theta"]) * math.sin(t["phi"]),
                    "w": -g * math.cos(t["theta"]) * math.cos(t["phi"])}
        # kinematic terms' Jacobians at trim (p = q = r = 0): v' has p w - r u, w' has q u - p v
        kinematic = {"v": {"p": self._w0, "r": -self._u0}, "w": {"q": self._u0, "p": -self._v0}}
        self._rows = {}
        for row in ("v", "w"):
            a = np.array(model.A[states.index(row)], dtype=float)
            for name, value in kinematic[row].items():
                a[states.index(name)] -= value
            for name in _GRAVITY_COLUMNS:
                a[states.index(name)] = 0.0
            self._rows[row] = ([float(x) for x in a],
                               [float(x) for x in model.B[states.index(row)]])
        iv, iw = states.index("v"), states.index("w")
        (a_v, b_v), (a_w, b_w) = self._rows["v"], self._rows["w"]
        det = a_v[iv] * a_w[iw] - a_v[iw] * a_w[iv]
        #: the inverse of the (dv, dw) block of the side and normal force rows
        self._inv = (a_w[iw] / det, -a_v[iw] / det, -a_w[iv] / det, a_v[iv] / det)
        rates = {states.index(n) for n in ("p", "q", "r")}
        velocities = {states.index(n) for n in ("u", "v", "w")}
        #: (state index, trim, side-force and normal-force coefficients, a rate) of the other
        #: states that act on the two rows
        self._terms = [(i, float(t[states[i]]), a_v[i], a_w[i], i in rates)
                       for i in range(len(states))
                       if i not in velocities and (a_v[i] != 0.0 or a_w[i] != 0.0)]
        order = [inputs.index(n) for n in input_order]
        #: the inputs' coefficients in ``input_order``
        self._inputs = [(b_v[j], b_w[j]) for j in order]
        self._V0 = math.sqrt(self._u0 ** 2 + self._v0 ** 2 + self._w0 ** 2)

    @property
    def trim_specific_force(self) -> tuple[float, float]:
        """(f_y, f_z) at trim, m/s^2 body axes: what the accelerometers read there."""
        return self._f0["v"], self._f0["w"]

    def velocity(self, airspeed: float, accel, x: list[float], du: list[float]
                 ) -> list[float] | None:
        """[du_a, dv_a, dw_a] (m/s, deviations from the trim body velocity) or None when the
        measurements cannot give them (non-finite, airspeed below 5 m/s).

        ``x``: the model state (absolute, the model's state order; its u, v, w are not used),
        ``du``: the input deviations from trim in ``input_order`` (the command being flown,
        whose direct force the accelerometer also sees)."""
        fy, fz = float(accel[1]), float(accel[2])
        if not (math.isfinite(airspeed) and airspeed > 5.0 and math.isfinite(fy + fz)):
            return None
        # the forces scale with the dynamic pressure: the specific force and the rate terms
        # (damping ~ q_bar * rate / V) brought to the trim airspeed V0, where the rows hold;
        # what they then give is the flow angles (alpha, beta), as at V0
        k = self._V0 / airspeed
        r1, r2 = fy * k * k - self._f0["v"], fz * k * k - self._f0["w"]
        for i, trim, cv, cw, rate in self._terms:
            d = (x[i] - trim) * k if rate else x[i] - trim
            r1 -= cv * d
            r2 -= cw * d
        for (cv, cw), d in zip(self._inputs, du):
            r1 -= cv * d
            r2 -= cw * d
        i11, i12, i21, i22 = self._inv
        v0 = self._v0 + i11 * r1 + i12 * r2
        w0 = self._w0 + i21 * r1 + i22 * r2
        # the flow direction at V0, the pitot's speed along it
        scale = airspeed / math.sqrt(self._u0 * self._u0 + v0 * v0 + w0 * w0)
        u, v, w = self._u0 * scale, v0 * scale, w0 * scale
        if not math.isfinite(u + v + w):
            return None
        return [u - self._u0, v - self._v0, w - self._w0]
