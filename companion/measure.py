"""The bridge's sensor messages (component 200) decoded into plain SI measurements.

The companion knows the aircraft only through these (design.md): HIL_SENSOR (IMU, magnetometer,
absolute and differential pressure, pressure altitude, temperature), HIL_GPS (position, ground
velocity NED), ATTITUDE (AHRS roll, pitch, yaw). Truth (component 201) never comes here.

Frames and units: body axes x forward, y right, z down; NED; SI; angles in radians; positions in
degrees (latitude, longitude) and metres AMSL. Times are simulation time in microseconds.

True airspeed from the pitot: ``companion.flight.wind.true_airspeed`` (V = sqrt(2 q / rho),
rho = p / (R T)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.flight.wind import true_airspeed


@dataclass
class GpsFix:
    """One HIL_GPS fix: received at ``time_us`` (sim), position deg/deg/m AMSL, velocity NED m/s."""
    time_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned: tuple[float, float, float]


@dataclass
class Measurements:
    """The latest value of every measured quantity (see the module docstring for frames/units).

    ``time_us`` is the last HIL_SENSOR's time. ``gps`` is None until the first fix; ``attitude``
    is (roll, pitch, yaw) from the AHRS, None until the first ATTITUDE, and ``attitude_rates``
    its (rollspeed, pitchspeed, yawspeed), rad/s.
    """
    time_us: int = -1
    gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mag: tuple[float, float, float] = (0.0, 0.0, 0.0)
    abs_pressure_pa: float = 0.0
    diff_pressure_pa: float = 0.0
    pressure_alt_m: float = 0.0
    temperature_k: float = 288.15
    airspeed_mps: float = 0.0
    fields_updated: int = 0
    attitude: tuple[float, float, float] | None = None
    attitude_rates: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    gps: GpsFix | None = None
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def ready(self) -> bool:
        """True once there is a sensor frame, an attitude and a GPS fix (enough to fly)."""
        return self.time_us >= 0 and self.attitude is not None and self.gps is not None

    def update(self, msg, kind: str | None = None) -> str | None:
        """Take one decoded bridge message (of type ``kind``, if the caller knows it); returns
        its type if it was a measurement, else None."""
        if kind is None:
            kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None:
            return None
        handler(self, msg)
        self.counts[kind] = self.counts.get(kind, 0) + 1
        return kind


def _hil_sensor(m: Measurements, msg) -> None:
    m.time_us = int(msg.time_usec)
    m.fields_updated = int(msg.fields_updated)
    m.gyro = (msg.xgyro, msg.ygyro, msg.zgyro)
    m.accel = (msg.xacc, msg.yacc, msg.zacc)
    m.mag = (msg.xmag, msg.ymag, msg.zmag)
    m.abs_pressure_pa = msg.abs_pressure * 100.0   # hPa on the wire
    m.diff_pressure_pa = msg.diff_pressure * 100.0
    m.pressure_alt_m = msg.pressure_alt
    m.temperature_k = msg.temperature + 273.15
    m.airspeed_mps = true_airspeed(m.diff_pressure_pa, m.abs_pressure_pa, m.temperature_k)


def _hil_gps(m: Measurements, msg) -> None:
    if msg.fix_type < 3:
        return
    m.gps = GpsFix(int(msg.time_usec), msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                   (msg.vn * 0.01, msg.ve * 0.01, msg.vd * 0.01))


def _attitude(m: Measurements, msg) -> None:
    m.attitude = (msg.roll, msg.pitch, msg.yaw)
    m.attitude_rates = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)


#: HIL_SENSOR fields_updated bit of the differential pressure (a new pitot sample)
DIFF_PRESSURE_UPDATED = 1 << 10

_HANDLERS = {"HIL_SENSOR": _hil_sensor, "HIL_GPS": _hil_gps, "ATTITUDE": _attitude}
