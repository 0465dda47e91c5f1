"""The autopilot's state vector from the measured messages (no truth).

``state_from_measurements`` maps the ground velocity NED (GPS, m/s), the attitude (AHRS roll,
pitch, yaw, rad), the body rates (gyro p, q, r, rad/s) and the altitude (baro or GPS, m AMSL)
to the 10-vector of the linear model's states in absolute SI units, in the model's order
``u, w, q, theta, h, v, p, r, phi, psi`` (``STATE_NAMES``): u, v, w are the BODY-axis velocities
relative to the GROUND, as in ``contract/data/*.json``. ``state_and_wind_floats`` does that and
rotates the wind estimate into body axes with the same rotation (the control step's call).
"""
from __future__ import annotations

import numpy as np

from companion.flight.wind import dcm_rows

STATE_NAMES = ("u", "w", "q", "theta", "h", "v", "p", "r", "phi", "psi")


def _to_body(rows, x: float, y: float, z: float) -> list[float]:
    """R' v on plain floats, R the body -> NED rotation given by its rows (``dcm_rows``; numpy's
    call overhead exceeds the arithmetic of a 3 x 3)."""
    r0, r1, r2 = rows
    return [r0[0] * x + r1[0] * y + r2[0] * z, r0[1] * x + r1[1] * y + r2[1] * z,
            r0[2] * x + r1[2] * y + r2[2] * z]


def state_and_wind_floats(vel_ned, attitude, gyro, altitude: float,
                          wind_ned=None) -> tuple[list[float], list[float] | None]:
    """(:func:`state_from_measurements`, :func:`wind_to_body` of ``wind_ned`` or None) as
    plain-float lists (the control step's call: the autopilot works on floats), the rotation
    computed once."""
    phi, theta, psi = attitude
    phi, theta, psi = float(phi), float(theta), float(psi)
    rows = dcm_rows(phi, theta, psi)
    vn, ve, vd = vel_ned
    u, v, w = _to_body(rows, float(vn), float(ve), float(vd))
    p, q, r = gyro
    state = [u, w, float(q), theta, float(altitude), v, float(p), float(r), phi, psi]
    if wind_ned is None:
        return state, None
    wn, we, wd = wind_ned.tolist() if isinstance(wind_ned, np.ndarray) else wind_ned
    return state, _to_body(rows, float(wn), float(we), float(wd))


def state_from_measurements(vel_ned, attitude, gyro, altitude: float) -> np.ndarray:
    """(10,) state [u, w, q, theta, h, v, p, r, phi, psi] in m/s, rad/s, rad, m.

    ``vel_ned``: ground velocity NED, m/s; ``attitude``: (roll, pitch, yaw) rad; ``gyro``:
    (p, q, r) body rates, rad/s; ``altitude``: m (AMSL, the same datum as the setpoints)."""
    return np.array(state_and_wind_floats(vel_ned, attitude, gyro, altitude)[0])


def wind_to_body(wind_ned, attitude) -> np.ndarray:
    """Wind NED (m/s, the velocity the air moves with) -> body axes (wind_u, wind_v, wind_w)."""
    phi, theta, psi = (float(a) for a in attitude)
    wn, we, wd = wind_ned
    return np.array(_to_body(dcm_rows(phi, theta, psi), float(wn), float(we), float(wd)))
