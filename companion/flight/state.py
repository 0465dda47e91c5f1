"""The autopilot's state vector from the measured messages (no truth).

``state_from_measurements`` maps the ground velocity NED (GPS, m/s), the attitude (AHRS roll,
pitch, yaw, rad), the body rates (gyro p, q, r, rad/s) and the altitude (baro or GPS, m AMSL)
to the 10-vector of the linear model's states in absolute SI units, in the model's order
``u, w, q, theta, h, v, p, r, phi, psi`` (``STATE_NAMES``): u, v, w are the BODY-axis velocities
relative to the GROUND, as in ``contract/data/*.json``. ``state_and_wind`` does that and
rotates the wind estimate into body axes with the same rotation (the control step's call).
"""
from __future__ import annotations

import math

import numpy as np

STATE_NAMES = ("u", "w", "q", "theta", "h", "v", "p", "r", "phi", "psi")


def _ned_to_body_rows(phi: float, theta: float, psi: float) -> tuple[tuple[float, ...], ...]:
    """The rows of :func:`ned_to_body` as plain floats."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return ((ct * cp, ct * sp, -st),
            (sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct),
            (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct))


def ned_to_body(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation matrix R' with v_body = R' v_ned for 3-2-1 (yaw, pitch, roll) Euler angles, rad."""
    return np.array(_ned_to_body_rows(phi, theta, psi))


def _rotate(rows, vector) -> list[float]:
    """rows @ vector on plain floats (3 x 3 by 3: numpy's call overhead exceeds the arithmetic)."""
    x, y, z = (float(c) for c in vector)
    return [r[0] * x + r[1] * y + r[2] * z for r in rows]


def state_and_wind(vel_ned, attitude, gyro, altitude: float,
                   wind_ned=None) -> tuple[np.ndarray, np.ndarray | None]:
    """(:func:`state_from_measurements`, :func:`wind_to_body` of ``wind_ned`` or None), the
    rotation computed once."""
    phi, theta, psi = (float(a) for a in attitude)
    rows = _ned_to_body_rows(phi, theta, psi)
    u, v, w = _rotate(rows, vel_ned)
    p, q, r = (float(g) for g in gyro)
    state = np.array([u, w, q, theta, float(altitude), v, p, r, phi, psi])
    return state, None if wind_ned is None else np.array(_rotate(rows, wind_ned))


def state_from_measurements(vel_ned, attitude, gyro, altitude: float) -> np.ndarray:
    """(10,) state [u, w, q, theta, h, v, p, r, phi, psi] in m/s, rad/s, rad, m.

    ``vel_ned``: ground velocity NED, m/s; ``attitude``: (roll, pitch, yaw) rad; ``gyro``:
    (p, q, r) body rates, rad/s; ``altitude``: m (AMSL, the same datum as the setpoints)."""
    return state_and_wind(vel_ned, attitude, gyro, altitude)[0]


def wind_to_body(wind_ned, attitude) -> np.ndarray:
    """Wind NED (m/s, the velocity the air moves with) -> body axes (wind_u, wind_v, wind_w)."""
    phi, theta, psi = (float(a) for a in attitude)
    return np.array(_rotate(_ned_to_body_rows(phi, theta, psi), wind_ned))
