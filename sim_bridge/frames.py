"""One physics frame's truth -> the MAVLink messages due at that frame (sensors noisy, truth exact).

Scheduling is in simulation frames only: a message of rate r is due at frame k when
``floor(k r / fs)`` steps up (and at frame 0), so over any second it goes r times, with no
wall-clock anywhere. HIL_SENSOR goes every frame; its ``fields_updated`` bits say which of
magnetometer, barometer (abs pressure, pressure altitude, temperature) and differential pressure are
new in that frame (the others repeat their last value). The IMU fields are new every frame.

Message contents (units as MAVLink defines them):

- HIL_SENSOR: gyro, accelerometer (body, SI), magnetometer (gauss), abs/diff pressure (hPa),
  pressure altitude (m), temperature (degC, true static temperature).
- HIL_GPS: a 3D fix of the truth ``latency_s`` ago plus errors; eph/epv 100 (HDOP 1.0),
  12 satellites, cog and vel from the noisy velocity.
- ATTITUDE: AHRS roll, pitch, yaw with their own noise; the rates are the same frame's gyro.
- GLOBAL_POSITION_INT: the last GNSS fix's position and velocity, altitude from the barometer,
  relative altitude to the start altitude, heading from the AHRS.
- VFR_HUD: airspeed from differential pressure with ISA density at the baro altitude, groundspeed
  and climb from the GNSS, AHRS heading, applied throttle, baro altitude.
- SYS_STATUS: sensors present/healthy and the bridge's counters (see ``docs/bridge.md``).
- Truth (component 201): HIL_STATE_QUATERNION (exact state); WIND_COV, the true TOTAL wind
  (NED, blowing towards, m/s; variances 0): JSBSim's ``atmosphere/total-wind-{north,east,down}-fps``,
  the steady wind plus gusts plus Dryden turbulence (``atmosphere/turb-*-fps``); and, with it at
  the same rate, DEBUG_VECT named ``WIND_MEAN``: the true MEAN wind, the same frame's wind
  without the turbulence: JSBSim's ``atmosphere/wind-{north,east,down}-fps``, which is what the
  bridge sets (steady + the scenario's gusts, :attr:`FrameEncoder.mean_wind_ned`). So in air
  without turbulence the two are the same wind, and WIND_COV minus WIND_MEAN is JSBSim's
  turbulence in the frame's state.

All of a frame's messages go out in ONE datagram, HIL_SENSOR last: it closes the frame, so a
peer that answers on HIL_SENSOR has seen everything of that frame (and is woken once a frame).
"""
from __future__ import annotations

import math
from typing import Callable

import contract.mavlink as contract
from contract.atmosphere import isa_density
from contract.wind import wind_from
from sim_bridge.fdm import FDMState
from sim_bridge.mavlink_io import MavlinkLink, mavlink2
from sim_bridge.scenario import Scenario
from sim_bridge.sensors import GnssFix, SensorSuite

__all__ = ["frame_time_us", "Schedule", "FrameEncoder", "IMU_FLAGS", "MAG_FLAGS", "BARO_FLAGS",
           "DIFF_FLAGS"]

IMU_FLAGS = 0x3F            # xacc..zgyro
MAG_FLAGS = 0x1C0           # xmag, ymag, zmag
BARO_FLAGS = 0x200 | 0x800 | 0x1000   # abs pressure, pressure alt, temperature
DIFF_FLAGS = 0x400

# SYS_STATUS sensor bits: 3D gyro, 3D accel, 3D mag, abs pressure, diff pressure, GPS
_SENSORS_PRESENT = 0x01 | 0x02 | 0x04 | 0x08 | 0x10 | 0x20

_HIL_SENSOR = mavlink2.MAVLink_hil_sensor_message
_ATTITUDE = mavlink2.MAVLink_attitude_message
_HIL_STATE_QUATERNION = mavlink2.MAVLink_hil_state_quaternion_message
_WIND_MEAN_NAME = contract.WIND_MEAN_NAME.encode()


def frame_time_us(k: int, rate_hz: float) -> int:
    """Simulation time of frame ``k`` in microseconds: round(k 1e6 / fs)."""
    return round(k * 1_000_000 / rate_hz)


class Schedule:
    """Which frames a message of ``rate_hz`` is due in, at physics rate ``fs`` (0 Hz: never).

    Due at frame 0 and whenever ``floor(k r / fs)`` increases, i.e. at ``k = ceil(m fs / r)``,
    m = 0, 1, 2, ...; remembers the last due frame in ``last_k``, the next in ``next_k``, whether
    the last frame asked was due in ``now`` and, when it was, the frames since the one before in
    ``since_k`` (0 at frame 0).
    """

    def __init__(self, rate_hz: float, fs: float) -> None:
        self.ratio = rate_hz / fs
        self.last_k = 0
        self.since_k = 0
        self.now = False
        self._m = 0
        self.next_k: float = 0 if self.ratio > 0.0 else math.inf

    def due(self, k: int) -> bool:
        if k < self.next_k:
            self.now = False
            return False
        self.since_k = k - self.last_k
        self.last_k = k
        self._m = math.floor(k * self.ratio + 1e-9) + 1
        self.next_k = math.ceil(self._m / self.ratio - 1e-9)
        self.now = True
        return True


def _cdeg(rad: float) -> int:
    """Heading in centidegrees, 0..35999."""
    return int(round(math.degrees(rad) * 100.0)) % 36000


def _i16(x: float) -> int:
    """``x`` rounded and saturated to int16."""
    v = int(round(x))
    return -32768 if v < -32768 else 32767 if v > 32767 else v


def _i16s(x: float, y: float, z: float) -> tuple[int, int, int]:
    """:func:`_i16` of three Python floats (``round`` of a float is already an int)."""
    x, y, z = round(x), round(y), round(z)
    return (-32768 if x < -32768 else 32767 if x > 32767 else x,
            -32768 if y < -32768 else 32767 if y > 32767 else y,
            -32768 if z < -32768 else 32767 if z > 32767 else z)


def _u16(x: float) -> int:
    """``x`` rounded and saturated to uint16."""
    v = int(round(x))
    return 0 if v < 0 else 65535 if v > 65535 else v


class FrameEncoder:
    """Builds and sends the messages of each frame; holds the sensors and their last readings.

    Most frames (7 of 12 at the default rates) carry only HIL_SENSOR with new IMU fields; the
    schedules of everything else are looked at only from the first frame any of them is due
    (``_next_due``), which is what makes a frame cheap. Messages and sensors of one rate share
    one :class:`Schedule` (their due frames are the same), so a frame asks each rate once."""

    def __init__(self, scenario: Scenario, link: MavlinkLink) -> None:
        fs = scenario.physics_rate_hz
        s, r = scenario.sensors, scenario.rates
        self.fs = fs
        self.link = link
        self.start_alt_m = scenario.start.alt_m
        self.suite = SensorSuite(s, scenario.seed, fs)
        by_rate: dict[float, Schedule] = {}
        self.sched = {name: by_rate.setdefault(rate, Schedule(rate, fs)) for name, rate in (
            ("mag", s.mag.rate_hz), ("baro", s.baro.rate_hz), ("pitot", s.airspeed.rate_hz),
            ("gnss", s.gnss.rate_hz), ("attitude", s.attitude.rate_hz),
            ("heartbeat", r.heartbeat_hz), ("global_position_int", r.global_position_int_hz),
            ("vfr_hud", r.vfr_hud_hz), ("sys_status", r.sys_status_hz),
            ("hil_state_quaternion", r.hil_state_quaternion_hz), ("wind_cov", r.wind_cov_hz))}
        self._clocks = list(by_rate.values())
        self._next_due: float = 0
        self.t_us = 0        #: time_usec of the last frame sent
        self._hil_sensor = link.queuer(_HIL_SENSOR)
        self._attitude = link.queuer(_ATTITUDE)
        self._hil_state_quaternion = link.queuer(_HIL_STATE_QUATERNION, truth=True)
        self._hil_gps = link.queuer(mavlink2.MAVLink_hil_gps_message)
        self._global_position_int = link.queuer(mavlink2.MAVLink_global_position_int_message)
        self._vfr_hud = link.queuer(mavlink2.MAVLink_vfr_hud_message)
        self._wind_cov = link.queuer(mavlink2.MAVLink_wind_cov_message, truth=True)
        self._wind_mean = link.queuer(mavlink2.MAVLink_debug_vect_message, truth=True)
        #: the wind without turbulence set on JSBSim for the step being flown, which the next
        #: frame's truth reports as WIND_MEAN (NED, blowing towards, m/s): the scenario's steady
        #: wind until the bridge sets gusts (``Bridge._apply_wind`` writes here what it writes
        #: to ``atmosphere/wind-*-fps``)
        self.mean_wind_ned: tuple[float, float, float] = tuple(
            wind_from(scenario.wind.speed_mps, scenario.wind.from_deg).tolist())
        self.mag: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.pressure_pa, self.baro_alt_m, self.diff_pa = 0.0, 0.0, 0.0
        self.fix: GnssFix | None = None
        self._fix_vel: list[float] = [0.0, 0.0, 0.0]    # self.fix.vel_ned as Python floats
        self.ahrs: tuple[float, float, float] = (0.0, 0.0, 0.0)
        #: returns the counters SYS_STATUS reports (set by the bridge loop)
        self.status_counters: Callable[[], dict[str, int]] = dict

    def send_frame(self, k: int, state: FDMState) -> bytes:
        """Send frame ``k``'s messages for FDM ``state``; returns the HIL_SENSOR bytes (re-sendable)."""
        t_us = self.t_us = frame_time_us(k, self.fs)
        s = state
        suite = self.suite
        gx, gy, gz, ax, ay, az = suite.imu.sample(s.p, s.q, s.r, s.ax, s.ay, s.az)
        suite.gnss.push(s.lat_rad, s.lon_rad, s.alt_m, (s.vn, s.ve, s.vd))
        flags = IMU_FLAGS
        if k >= self._next_due:
            for clock in self._clocks:
                clock.due(k)
            flags |= self._sample_slow_sensors(s)
            self._send_slow(t_us, s, (gx, gy, gz))
            self._next_due = min([clock.next_k for clock in self._clocks])
        # HIL_SENSOR last: it closes the frame, so a peer answering it has seen the whole frame
        mag = self.mag
        sensor = self._hil_sensor(
            t_us, ax, ay, az, gx, gy, gz, mag[0], mag[1], mag[2],
            self.pressure_pa / 100.0, self.diff_pa / 100.0, self.baro_alt_m,
            s.temperature_k - 273.15, flags, 0)
        self.link.flush()
        return sensor

    def _sample_slow_sensors(self, s: FDMState) -> int:
        """Sample the magnetometer, barometer and pitot where due (their schedules asked this
        frame); their ``fields_updated`` bits."""
        suite, sched = self.suite, self.sched
        flags = 0
        if sched["mag"].now:
            self.mag = suite.mag.measure((s.qw, s.qx, s.qy, s.qz))
            flags |= MAG_FLAGS
        baro = sched["baro"]
        if baro.now:
            self.pressure_pa, self.baro_alt_m = suite.baro.measure(s.alt_m, baro.since_k / self.fs)
            flags |= BARO_FLAGS
        if sched["pitot"].now:
            self.diff_pa = suite.pitot.measure(s.density, s.airspeed)
            flags |= DIFF_FLAGS
        return flags

    def _send_slow(self, t_us: int, s: FDMState, gyro: tuple[float, float, float]) -> None:
        """Queue the messages below the physics rate that are due in this frame (GNSS fix and
        ATTITUDE first: telemetry reports them)."""
        sched = self.sched
        gnss, attitude = sched["gnss"], sched["attitude"]
        if gnss.now:
            self.fix = self.suite.gnss.measure(gnss.since_k / self.fs)
            self._fix_vel = self.fix.vel_ned.tolist()   # Python floats: numpy scalars cost more
            self._send_gps(t_us)
        if attitude.now:
            a = self.ahrs = self.suite.ahrs.measure((s.phi, s.theta, s.psi),
                                                    attitude.since_k / self.fs)
            self._attitude(t_us // 1000, a[0], a[1], a[2], *gyro)
        self._send_telemetry(t_us, s)
        self._send_truth(t_us, s)

    def _send_gps(self, t_us: int) -> None:
        f = self.fix
        vn, ve, vd = self._fix_vel
        self._hil_gps(   # wire order: ..., cog, fix_type 3 (3D), 12 satellites, id 0, yaw 0
            t_us, int(round(math.degrees(f.lat_rad) * 1e7)),
            int(round(math.degrees(f.lon_rad) * 1e7)), int(round(f.alt_m * 1000.0)), 100, 100,
            _u16(math.hypot(vn, ve) * 100.0), *_i16s(vn * 100.0, ve * 100.0, vd * 100.0),
            _cdeg(math.atan2(ve, vn)), 3, 12, 0, 0)

    def _send_telemetry(self, t_us: int, state: FDMState) -> None:
        sched, f, a, (vn, ve, vd) = self.sched, self.fix, self.ahrs, self._fix_vel
        if sched["global_position_int"].now:
            self._global_position_int(
                t_us // 1000, int(round(math.degrees(f.lat_rad) * 1e7)),
                int(round(math.degrees(f.lon_rad) * 1e7)), int(round(self.baro_alt_m * 1000.0)),
                int(round((self.baro_alt_m - self.start_alt_m) * 1000.0)),
                *_i16s(vn * 100.0, ve * 100.0, vd * 100.0), _cdeg(a[2]))
        if sched["vfr_hud"].now:
            rho = isa_density(self.baro_alt_m)
            airspeed = math.sqrt(2.0 * max(self.diff_pa, 0.0) / rho)
            self._vfr_hud(   # wire order: the floats, then heading and throttle
                airspeed, math.hypot(vn, ve), self.baro_alt_m, -vd, _cdeg(a[2]) // 100,
                _u16(state.throttle * 100.0))
        if sched["sys_status"].now:
            c = self.status_counters()
            self.link.queue(mavlink2.MAVLink_sys_status_message(
                _SENSORS_PRESENT, _SENSORS_PRESENT, _SENSORS_PRESENT, 0, 65535, -1, -1, 0,
                _u16(c.get("malformed", 0)), _u16(c.get("unknown", 0)),
                _u16(c.get("lockstep_timeouts", 0)), _u16(c.get("resent_frames", 0)),
                _u16(c.get("failsafe_engagements", 0))))
        if sched["heartbeat"].now:
            self.link.queue(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink2.MAV_STATE_ACTIVE, 3))

    def _send_truth(self, t_us: int, s: FDMState) -> None:
        sched = self.sched
        if sched["hil_state_quaternion"].now:
            g = 1000.0 / 9.80665                                   # m/s^2 -> mG
            eas = s.airspeed * math.sqrt(s.density / 1.225)
            self._hil_state_quaternion(
                t_us, s.qw, s.qx, s.qy, s.qz, s.p, s.q, s.r,
                round(math.degrees(s.lat_rad) * 1e7), round(math.degrees(s.lon_rad) * 1e7),
                round(s.alt_m * 1000.0),
                *_i16s(s.vn * 100.0, s.ve * 100.0, s.vd * 100.0),
                _u16(eas * 100.0), _u16(s.airspeed * 100.0),
                *_i16s(s.ax * g, s.ay * g, s.az * g))
        if sched["wind_cov"].now:
            self._wind_cov(t_us, s.wn, s.we, s.wd, 0.0, 0.0, s.alt_m, 0.0, 0.0)
            self._wind_mean(t_us, *self.mean_wind_ned, _WIND_MEAN_NAME)
