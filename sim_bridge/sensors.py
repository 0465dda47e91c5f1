"""Sensor models of the bridge: IMU, magnetometer, barometer, pitot, GNSS and an AHRS.

Every sensor draws ONLY from its own ``numpy.random.Generator``, made by :func:`sensor_rng` from
the scenario seed and the sensor's name, so adding or removing a sensor never changes another's
draws. Draws happen on simulation-time schedules only, so a run is reproducible byte for byte.

Defaults (``scenario.Sensors``) are ``reference/sensors.md``. White noise given as a density N is
sampled at rate fs with standard deviation ``N * sqrt(fs)``. Gauss-Markov errors are first order,
started from their stationary distribution. Frames: NED for navigation, body x fwd, y right, z down.

Speed: the sensors sampled at 50 Hz and more draw their standard normals in blocks
(:class:`_Normals`) and do their arithmetic on Python floats (numpy's per-call overhead on
3-vectors costs more than the physics). A generator's standard normals are the same numbers
whether drawn one, three or a thousand at a time, and the float arithmetic is the same IEEE
operations in the same order, so every reading is bit for bit what one draw per call gives.
"""
from __future__ import annotations

import math
import zlib
from collections import deque
from dataclasses import dataclass

import numpy as np

from contract.atmosphere import isa_pressure
from contract.rotation import quat_to_dcm
from sim_bridge.scenario import Sensors

__all__ = ["sensor_rng", "GaussMarkov", "Imu", "Magnetometer", "Barometer", "PitotSensor", "Gnss", "GnssFix",
           "Ahrs", "SensorSuite"]


# WGS-84 ellipsoid, for turning NED position errors into latitude and longitude
_A, _E2 = 6378137.0, 6.69437999014e-3


def sensor_rng(seed: int, name: str) -> np.random.Generator:
    """The generator of sensor ``name``: ``SeedSequence(seed, spawn_key=(crc32(name),))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(name.encode()),)))


class _Normals:
    """Standard normals of ``rng``, ``n`` at a time as a list of floats, drawn ``_BLOCK`` calls
    ahead (the same numbers, in the same order, as ``rng.standard_normal(n)`` call by call)."""

    _BLOCK = 1024

    def __init__(self, rng: np.random.Generator, n: int) -> None:
        self._rng = rng
        self._n = n
        self._rows: list[list[float]] = []

    def next(self) -> list[float]:
        if not self._rows:
            self._rows = self._rng.standard_normal((self._BLOCK, self._n)).tolist()
            self._rows.reverse()
        return self._rows.pop()


class GaussMarkov:
    """First-order Gauss-Markov error: x+ = phi x + sigma sqrt(1 - phi^2) w, phi = exp(-dt/tau).

    Started from the stationary distribution N(0, sigma^2), so its variance is sigma^2 always.
    ``sigma`` an array (one error per element) or a float (a scalar error, Python floats).
    """

    def __init__(self, rng: np.random.Generator, sigma: np.ndarray | float, tau_s: float) -> None:
        self._rng = rng
        self._tau = tau_s
        if isinstance(sigma, float):
            self._sigma: np.ndarray | float = sigma
            self.value: np.ndarray | float = sigma * float(rng.standard_normal())
        else:
            self._sigma = np.asarray(sigma, dtype=float)
            self.value = self._sigma * rng.standard_normal(self._sigma.shape)

    def step(self, dt_s: float) -> np.ndarray | float:
        """Advance by ``dt_s`` seconds with a draw of the generator; returns the new error."""
        w = self._rng.standard_normal(np.shape(self._sigma))
        return self.advance(dt_s, w if isinstance(self._sigma, np.ndarray) else float(w))

    def advance(self, dt_s: float, w: np.ndarray | float) -> np.ndarray | float:
        """Advance by ``dt_s`` seconds with the standard normal sample(s) ``w`` given."""
        phi = math.exp(-dt_s / self._tau)
        self.value = phi * self.value + self._sigma * math.sqrt(1.0 - phi * phi) * w
        return self.value


class _WhiteWithBias:
    """3-axis sensor error: turn-on bias (uniform in +/- b, drawn once) + white noise, made
    ``_BLOCK`` samples at a time (:meth:`block`)."""

    _BLOCK = 1024

    def __init__(self, rng: np.random.Generator, density: float, bias_max: float, rate_hz: float):
        self._rng = rng
        self.bias = rng.uniform(-bias_max, bias_max, 3)
        self.sigma = density * math.sqrt(rate_hz)

    def block(self) -> np.ndarray:
        """(``_BLOCK``, 3) errors, bias + noise, of the next ``_BLOCK`` samples."""
        return self.bias + self.sigma * self._rng.standard_normal((self._BLOCK, 3))


class Imu:
    """Gyro (rad/s) and accelerometer (specific force, m/s^2), both sampled every physics frame.

    Gyro and accelerometer have separate generators (``"gyro"``, ``"accel"``); both draw a
    block of errors at the same samples, kept as one flat list of floats (six a sample).
    """

    def __init__(self, cfg: Sensors, seed: int, rate_hz: float) -> None:
        self.gyro = _WhiteWithBias(sensor_rng(seed, "gyro"), cfg.gyro.noise_density,
                                   cfg.gyro.turn_on_bias, rate_hz)
        self.accel = _WhiteWithBias(sensor_rng(seed, "accel"), cfg.accel.noise_density,
                                    cfg.accel.turn_on_bias, rate_hz)
        self._errors: list[float] = []     # per sample: gyro x y z, accel x y z
        self._i = 0

    def measure(self, omega_body, accel_body) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(gyro, accel) measurements (3 floats each) from the true body rates and specific
        force (3 numbers each; arrays work): :meth:`sample`."""
        m = self.sample(*omega_body, *accel_body)
        return m[:3], m[3:]

    def sample(self, p: float, q: float, r: float, ax: float, ay: float, az: float
               ) -> tuple[float, float, float, float, float, float]:
        """Gyro x, y, z (rad/s) and accelerometer x, y, z (m/s^2) readings: truth + bias +
        noise, from the true body rates and specific force (Python floats: the frame loop's
        call)."""
        i, e = self._i, self._errors
        if i == len(e):
            e = self._errors = np.hstack((self.gyro.block(), self.accel.block())).ravel().tolist()
            i = 0
        self._i = i + 6
        return (p + e[i], q + e[i + 1], r + e[i + 2], ax + e[i + 3], ay + e[i + 4], az + e[i + 5])


class Magnetometer:
    """Body-axis magnetic field (gauss) of a constant NED field ``field_ned_gauss`` + white noise.

    The field is fixed in space and time (no WMM): a few kilometres of flight do not need more.
    """

    def __init__(self, cfg: Sensors, seed: int) -> None:
        self._normals = _Normals(sensor_rng(seed, "mag"), 3)
        self._field = tuple(float(c) for c in cfg.mag.field_ned_gauss)
        self._sigma = float(cfg.mag.noise_gauss)

    def measure(self, quat) -> tuple[float, float, float]:
        """m_body = R(q)^T m_ned + noise (R of :func:`contract.rotation.quat_to_dcm`, the
        product summed as Python floats in a fixed order); ``quat`` (w, x, y, z)."""
        fn, fe, fd = self._field
        s = self._sigma
        nx, ny, nz = self._normals.next()
        nx, ny, nz = s * nx, s * ny, s * nz
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = quat_to_dcm(quat).tolist()
        return (r00 * fn + r10 * fe + r20 * fd + nx, r01 * fn + r11 * fe + r21 * fd + ny,
                r02 * fn + r12 * fe + r22 * fd + nz)


class Barometer:
    """Static pressure from ISA at the true altitude plus an altitude error.

    The error is white (``noise_m``) plus a random walk (``random_walk_m`` m/sqrt(s)); the reported
    pressure is ``isa_pressure(h + e)``, so pressure and pressure altitude agree.
    """

    def __init__(self, cfg: Sensors, seed: int) -> None:
        self._normals = _Normals(sensor_rng(seed, "baro"), 2)
        self._white = float(cfg.baro.noise_m)
        self._walk = float(cfg.baro.random_walk_m)
        self.drift_m = 0.0

    def measure(self, alt_m: float, dt_s: float) -> tuple[float, float]:
        """(pressure Pa, pressure altitude m) after ``dt_s`` seconds of drift."""
        w = self._normals.next()
        self.drift_m += self._walk * math.sqrt(dt_s) * w[0]
        h = alt_m + self.drift_m + self._white * w[1]
        return isa_pressure(h), h


class PitotSensor:
    """Differential pressure (Pa): q = 0.5 rho Va^2 (1 + scale_error) + white noise."""

    def __init__(self, cfg: Sensors, seed: int) -> None:
        self._normals = _Normals(sensor_rng(seed, "airspeed"), 1)
        self._sigma = float(cfg.airspeed.noise_pa)
        self._scale = 1.0 + cfg.airspeed.scale_error

    def measure(self, density: float, airspeed: float) -> float:
        return 0.5 * density * airspeed * airspeed * self._scale + \
            self._sigma * self._normals.next()[0]


@dataclass(frozen=True)
class GnssFix:
    """One GNSS fix: geodetic position (rad, m AMSL) and NED velocity (m/s)."""
    lat_rad: float
    lon_rad: float
    alt_m: float
    vel_ned: np.ndarray


class Gnss:
    """GNSS receiver with latency: :meth:`push` the truth every frame, :meth:`measure` at its rate.

    The fix is the truth of ``round(latency * fs)`` frames ago plus a Gauss-Markov position error
    (tau ``pos_gm_tau_s``) and white position and velocity noise.
    """

    def __init__(self, cfg: Sensors, seed: int, physics_rate_hz: float) -> None:
        g = cfg.gnss
        self._rng = sensor_rng(seed, "gnss")
        self._gm = GaussMarkov(self._rng, np.array([g.pos_gm_h_m, g.pos_gm_h_m, g.pos_gm_v_m]),
                               g.pos_gm_tau_s)
        self._white = np.array([g.pos_white_m] * 3)
        self._vel = np.array([g.vel_h_mps, g.vel_h_mps, g.vel_v_mps])
        self._buffer: deque = deque(maxlen=round(g.latency_s * physics_rate_hz) + 1)

    def push(self, lat_rad: float, lon_rad: float, alt_m: float, vel_ned: np.ndarray) -> None:
        """Record this frame's truth (the fix sent later is taken from here)."""
        self._buffer.append((lat_rad, lon_rad, alt_m, vel_ned))

    def measure(self, dt_s: float) -> GnssFix:
        """A fix of the truth ``latency`` ago; ``dt_s`` is the time since the previous fix."""
        lat, lon, alt, vel = self._buffer[0]
        err = self._gm.step(dt_s) + self._white * self._rng.standard_normal(3)
        s, c = math.sin(lat), math.cos(lat)
        w = math.sqrt(1.0 - _E2 * s * s)
        r_meridian = _A * (1.0 - _E2) / w ** 3 + alt
        r_normal = _A / w + alt
        return GnssFix(lat + err[0] / r_meridian, lon + err[1] / (r_normal * c), alt - err[2],
                       np.asarray(vel) + self._vel * self._rng.standard_normal(3))


class Ahrs:
    """Attitude as an AHRS reports it: roll, pitch, heading with white noise, heading also with a
    Gauss-Markov error (the one that matters for wind estimation)."""

    def __init__(self, cfg: Sensors, seed: int) -> None:
        a = cfg.attitude
        rng = sensor_rng(seed, "attitude")
        self._white = np.radians([a.roll_pitch_deg, a.roll_pitch_deg, a.heading_deg]).tolist()
        self._gm = GaussMarkov(rng, math.radians(a.heading_gm_deg), a.heading_gm_tau_s)
        self._normals = _Normals(rng, 4)     # per reading: 3 white, then the Gauss-Markov step

    def measure(self, euler, dt_s: float) -> tuple[float, float, float]:
        """(roll, pitch, yaw) rad, yaw wrapped to [-pi, pi); ``euler`` (rad) as Python floats."""
        w0, w1, w2, g = self._normals.next()
        r, p, y = euler
        s0, s1, s2 = self._white
        yaw = y + s2 * w2
        yaw = (yaw + self._gm.advance(dt_s, g) + math.pi) % (2.0 * math.pi) - math.pi
        return (r + s0 * w0, p + s1 * w1, yaw)


class SensorSuite:
    """All sensors of one run, each with its own generator from ``seed``."""

    def __init__(self, cfg: Sensors, seed: int, physics_rate_hz: float) -> None:
        self.imu = Imu(cfg, seed, physics_rate_hz)
        self.mag = Magnetometer(cfg, seed)
        self.baro = Barometer(cfg, seed)
        self.pitot = PitotSensor(cfg, seed)
        self.gnss = Gnss(cfg, seed, physics_rate_hz)
        self.ahrs = Ahrs(cfg, seed)
