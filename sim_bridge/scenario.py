"""Scenario files: where the aircraft starts, the weather it flies in, how noisy its sensors are.

A scenario is a TOML file (read with the standard library's ``tomllib``) turned into frozen
dataclasses. Every key is optional; a missing key takes the default below, which for the sensors
is exactly ``reference/sensors.md``. A wrong key, a wrong type or a value out of range is a
:class:`ScenarioError` naming the file and the dotted key (``wind.gusts[1].duration_s``); the CLI
turns it into exit code 2.

Units are SI; angles are degrees in the file (``*_deg`` keys) and are converted at use. Wind is
meteorological: ``wind.speed_mps`` blowing FROM ``wind.from_deg`` (degrees true).
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from contract.wait import DEFAULT_SPIN_S, MAX_SPIN_S

__all__ = ["ScenarioError", "Scenario", "load_scenario", "parse_scenario", "key_table"]


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the dotted key."""


def _num(default: float, lo: float | None = None, hi: float | None = None, *, doc: str,
         lo_open: bool = False, kind: type = float) -> Any:
    """A numeric field with an inclusive range (``lo_open`` makes the lower bound exclusive)."""
    return field(default=default, metadata={"kind": kind, "lo": lo, "hi": hi, "lo_open": lo_open,
                                            "doc": doc})


def _choice(default: str, choices: tuple[str, ...], *, doc: str) -> Any:
    return field(default=default, metadata={"kind": str, "choices": choices, "doc": doc})


def _flag(default: bool, *, doc: str) -> Any:
    return field(default=default, metadata={"kind": bool, "doc": doc})


def _vec3(default: tuple[float, float, float], *, doc: str) -> Any:
    return field(default=default, metadata={"kind": "vec3", "doc": doc})


def _table(cls: type) -> Any:
    return field(default_factory=cls, metadata={"kind": "table"})


@dataclass(frozen=True)
class Start:
    """Initial condition: the bridge trims wings-level flight here before frame 0."""
    lat_deg: float = _num(52.0722, -89.0, 89.0,
                          doc="start latitude, deg (Cranfield, the home of missions/)")
    lon_deg: float = _num(-0.6161, -180.0, 180.0, doc="start longitude, deg")
    alt_m: float = _num(1000.0, 50.0, 10000.0, doc="start altitude, m AMSL")
    airspeed_mps: float = _num(23.0, 15.0, 50.0, doc="trim true airspeed, m/s (AeroSim validity)")
    heading_deg: float = _num(0.0, 0.0, 360.0, doc="initial heading, deg true")


@dataclass(frozen=True)
class Gust:
    """A discrete 1-cosine gust (MIL-F-8785C shape), added to the steady wind.

    ``v(t) = peak/2 * (1 - cos(2 pi (t - start)/duration))`` for ``start <= t <= start+duration``,
    zero otherwise; NED, blowing-towards, m/s.
    """
    start_s: float = _num(0.0, 0.0, doc="gust onset, s of simulation time")
    duration_s: float = _num(1.0, 0.0, 600.0, lo_open=True, doc="gust length, s")
    peak_ned_mps: tuple[float, float, float] = _vec3((0.0, 0.0, 0.0),
                                                     doc="peak gust velocity NED (towards), m/s")

    def velocity(self, t_s: float) -> tuple[float, float, float]:
        """Gust velocity NED (m/s) at simulation time ``t_s``."""
        tau = (t_s - self.start_s) / self.duration_s
        if not 0.0 <= tau <= 1.0:
            return (0.0, 0.0, 0.0)
        a = 0.5 * (1.0 - math.cos(2.0 * math.pi * tau))
        return (a * self.peak_ned_mps[0], a * self.peak_ned_mps[1], a * self.peak_ned_mps[2])


#: MIL-F-8785C severities -> (JSBSim probability-of-exceedance index, wind at 20 ft in m/s).
#: JSBSim's FGWinds documents index 3 = light, 4 = moderate, 6 = severe; the 20 ft winds are the
#: specification's 15, 30 and 45 knots, used below 2000 ft above sea level only (above, the
#: index alone sets the intensity: ``bridge.HIGH_ALTITUDE_TURBULENCE_M``, docs/bridge.md).
TURBULENCE_SEVERITIES: dict[str, tuple[int, float]] = {
    "none": (0, 0.0),
    "light": (3, 15 * 0.514444),
    "moderate": (4, 30 * 0.514444),
    "severe": (6, 45 * 0.514444),
}


@dataclass(frozen=True)
class Turbulence:
    """Dryden turbulence, JSBSim's MIL-spec model (``atmosphere/turb-type`` 3), seeded from ``seed``."""
    severity: str = _choice("none", tuple(TURBULENCE_SEVERITIES),
                            doc="none, light, moderate or severe (MIL-F-8785C)")
    wind_at_20ft_mps: float = _num(-1.0, -1.0, 40.0,
                                   doc="low-altitude reference wind (below 2000 ft AMSL), m/s; "
                                       "-1 = the severity's")


@dataclass(frozen=True)
class Wind:
    """Steady wind, gusts and turbulence."""
    speed_mps: float = _num(0.0, 0.0, 40.0, doc="steady wind speed, m/s")
    from_deg: float = _num(270.0, 0.0, 360.0, doc="direction the wind blows FROM, deg true")
    gusts: tuple[Gust, ...] = field(default=(), metadata={"kind": "list", "item": Gust})
    turbulence: Turbulence = _table(Turbulence)


@dataclass(frozen=True)
class GnssNoise:
    """GNSS (HIL_GPS): first-order Gauss-Markov position error plus white noise, white velocity."""
    rate_hz: float = _num(5.0, 0.1, 50.0, doc="fix rate, Hz")
    latency_s: float = _num(0.1, 0.0, 1.0, doc="age of the fix when sent, s")
    pos_gm_h_m: float = _num(0.8, 0.0, 100.0, doc="Gauss-Markov sigma, north and east each, m")
    pos_gm_v_m: float = _num(1.5, 0.0, 100.0, doc="Gauss-Markov sigma, down, m")
    pos_gm_tau_s: float = _num(30.0, 0.0, 1e5, lo_open=True, doc="Gauss-Markov time constant, s")
    pos_white_m: float = _num(0.2, 0.0, 100.0, doc="white position noise, each axis, m")
    vel_h_mps: float = _num(0.1, 0.0, 10.0, doc="white velocity noise, north and east, m/s")
    vel_v_mps: float = _num(0.2, 0.0, 10.0, doc="white velocity noise, down, m/s")


@dataclass(frozen=True)
class AirspeedNoise:
    """Differential pressure 0.5 rho Va^2 (1 + scale_error) + white noise."""
    rate_hz: float = _num(50.0, 0.1, 1000.0, doc="update rate, Hz")
    noise_pa: float = _num(1.0, 0.0, 100.0, doc="white noise on differential pressure, Pa")
    scale_error: float = _num(0.0, -0.5, 0.5, doc="relative scale error of the pressure")


@dataclass(frozen=True)
class BaroNoise:
    """Barometer: ISA pressure at the true altitude plus an altitude error (white + random walk)."""
    rate_hz: float = _num(50.0, 0.1, 1000.0, doc="update rate, Hz")
    noise_m: float = _num(0.3, 0.0, 100.0, doc="white altitude noise, m")
    random_walk_m: float = _num(0.02, 0.0, 10.0, doc="altitude random walk, m/sqrt(s)")


@dataclass(frozen=True)
class GyroNoise:
    """Rate gyro, sampled every physics frame: white noise density and a uniform turn-on bias."""
    noise_density: float = _num(0.005, 0.0, 1.0, doc="white noise density, rad/s/sqrt(Hz)")
    turn_on_bias: float = _num(0.002, 0.0, 1.0, doc="turn-on bias drawn uniform in +/- this, rad/s")


@dataclass(frozen=True)
class AccelNoise:
    """Accelerometer (specific force), sampled every physics frame."""
    noise_density: float = _num(0.03, 0.0, 10.0, doc="white noise density, m/s^2/sqrt(Hz)")
    turn_on_bias: float = _num(0.05, 0.0, 10.0, doc="turn-on bias drawn uniform in +/- this, m/s^2")


@dataclass(frozen=True)
class MagNoise:
    """Magnetometer: a constant NED Earth field rotated into body axes, plus white noise."""
    rate_hz: float = _num(50.0, 0.1, 1000.0, doc="update rate, Hz")
    noise_gauss: float = _num(0.005, 0.0, 1.0, doc="white noise, each axis, gauss")
    field_ned_gauss: tuple[float, float, float] = _vec3(
        (0.193, 0.002, 0.445), doc="constant field NED, gauss (about the WMM at 52.1 N 0.6 W)")


@dataclass(frozen=True)
class AttitudeNoise:
    """ATTITUDE as an AHRS reports it: white roll/pitch/heading noise plus Gauss-Markov heading."""
    rate_hz: float = _num(50.0, 0.1, 1000.0, doc="update rate, Hz")
    roll_pitch_deg: float = _num(0.3, 0.0, 45.0, doc="white roll and pitch noise, deg")
    heading_deg: float = _num(1.0, 0.0, 45.0, doc="white heading noise, deg")
    heading_gm_deg: float = _num(0.5, 0.0, 45.0, doc="Gauss-Markov heading error sigma, deg")
    heading_gm_tau_s: float = _num(100.0, 0.0, 1e5, lo_open=True, doc="its time constant, s")


@dataclass(frozen=True)
class Sensors:
    """Per-sensor noise and bias; defaults are ``reference/sensors.md`` exactly."""
    gnss: GnssNoise = _table(GnssNoise)
    airspeed: AirspeedNoise = _table(AirspeedNoise)
    baro: BaroNoise = _table(BaroNoise)
    gyro: GyroNoise = _table(GyroNoise)
    accel: AccelNoise = _table(AccelNoise)
    mag: MagNoise = _table(MagNoise)
    attitude: AttitudeNoise = _table(AttitudeNoise)


@dataclass(frozen=True)
class Rates:
    """Send rates of the periodic messages, Hz of simulation time (HIL_SENSOR goes every frame,
    HIL_GPS at ``sensors.gnss.rate_hz``, ATTITUDE at ``sensors.attitude.rate_hz``)."""
    heartbeat_hz: float = _num(1.0, 0.0, 1000.0, doc="HEARTBEAT (sensors component); 0 = never")
    global_position_int_hz: float = _num(10.0, 0.0, 1000.0, doc="GLOBAL_POSITION_INT")
    vfr_hud_hz: float = _num(10.0, 0.0, 1000.0, doc="VFR_HUD")
    sys_status_hz: float = _num(1.0, 0.0, 1000.0, doc="SYS_STATUS (carries the counters)")
    hil_state_quaternion_hz: float = _num(50.0, 0.0, 1000.0, doc="truth HIL_STATE_QUATERNION")
    wind_cov_hz: float = _num(10.0, 0.0, 1000.0,
                               doc="truth WIND_COV (true wind NED) and DEBUG_VECT `WIND_MEAN`")


@dataclass(frozen=True)
class Lockstep:
    """Lockstep with the companion (the default), or realtime pacing."""
    enabled: bool = _flag(True, doc="lockstep (true) or realtime (false)")
    timeout_s: float = _num(0.1, 0.001, 60.0, doc="wall-clock wait for a frame's answer, s")
    resends: int = _num(20, 0, 1000, kind=int,
                       doc="re-sends of a frame's HIL_SENSOR before giving up")
    connect_timeout_s: float = _num(60.0, 0.0, 3600.0,
                                    doc="wall-clock wait for the companion's first answer, s")
    speedup: float = _num(1.0, 0.0, 1000.0, lo_open=True,
                          doc="realtime speed-up (fractional allowed); also paces a lost link")
    pace: float = _num(0.0, 0.0, 1000.0,
                       doc="lockstep at most this many times real time, as PX4's "
                           "PX4_SIM_SPEED_FACTOR (0: as fast as the two processes go)")
    spin_s: float = _num(DEFAULT_SPIN_S, 0.0, MAX_SPIN_S,
                         doc="wall-clock part of each lockstep wait spent polling before sleeping, s")


@dataclass(frozen=True)
class Failsafe:
    """What the bridge flies when actuator commands stop: trim, wings level, then a circle."""
    timeout_s: float = _num(0.5, 0.0, 60.0, lo_open=True,
                            doc="realtime: sim seconds without a command before failsafe")
    level_s: float = _num(5.0, 0.0, 600.0, doc="wings-level phase before circling, s")
    circle_bank_deg: float = _num(20.0, -45.0, 45.0, doc="circle bank angle, deg (+ = right)")


@dataclass(frozen=True)
class Scenario:
    """A whole scenario. ``source`` is the file it came from (``<defaults>`` if none)."""
    seed: int = _num(1, 0, 2**63 - 1, kind=int, doc="the one random seed (sensors, turbulence)")
    physics_rate_hz: float = _num(120.0, 10.0, 2000.0, doc="JSBSim rate = HIL_SENSOR rate, Hz")
    start: Start = _table(Start)
    wind: Wind = _table(Wind)
    sensors: Sensors = _table(Sensors)
    rates: Rates = _table(Rates)
    lockstep: Lockstep = _table(Lockstep)
    failsafe: Failsafe = _table(Failsafe)
    source: str = field(default="<defaults>", metadata={"kind": "internal"})

    def digest(self) -> str:
        """8 hex digits identifying every value (not the file name): equal digests, equal runs."""
        return hashlib.sha256(repr(dataclasses.replace(self, source="")).encode()).hexdigest()[:8]

    def to_toml(self) -> str:
        """The scenario as a complete scenario file (every key; :func:`parse_scenario` reads it
        back to an equal scenario, ``digest`` and all)."""
        import tomli_w
        return tomli_w.dumps(_table_of(self))

    def with_overrides(self, *, seed: int | None = None, wind_speed_mps: float | None = None,
                       wind_from_deg: float | None = None, turbulence: str | None = None,
                       start: Start | None = None, lockstep: bool | None = None,
                       speedup: float | None = None,
                       lockstep_timeout_s: float | None = None,
                       lockstep_spin_s: float | None = None) -> Scenario:
        """A copy with command-line overrides applied (validated like file values).
        ``speedup`` is the command line's ``--speedup``: the realtime pace
        (``lockstep.speedup``) when the copy runs realtime, else the lockstep's ceiling
        (``lockstep.pace``)."""
        sc = self
        if start is not None:
            for f in dataclasses.fields(Start):
                _check_value(Start, f.name, getattr(start, f.name), f"start.{f.name}",
                             "command line")
            sc = dataclasses.replace(sc, start=start)
        if seed is not None:
            _check_value(Scenario, "seed", seed, "seed", "command line")
            sc = dataclasses.replace(sc, seed=seed)
        wind = sc.wind
        if wind_speed_mps is not None:
            _check_value(Wind, "speed_mps", wind_speed_mps, "wind.speed_mps", "command line")
            wind = dataclasses.replace(wind, speed_mps=wind_speed_mps)
        if wind_from_deg is not None:
            _check_value(Wind, "from_deg", wind_from_deg % 360.0, "wind.from_deg", "command line")
            wind = dataclasses.replace(wind, from_deg=wind_from_deg % 360.0)
        if turbulence is not None:
            _check_value(Turbulence, "severity", turbulence, "wind.turbulence.severity",
                         "command line")
            wind = dataclasses.replace(wind, turbulence=dataclasses.replace(wind.turbulence,
                                                                            severity=turbulence))
        ls = sc.lockstep
        if lockstep is not None:
            ls = dataclasses.replace(ls, enabled=lockstep)
        if speedup is not None:
            key = "pace" if ls.enabled else "speedup"
            # a speed-up either way: > 0 (a pace of 0 in a file means unpaced)
            _check_value(Lockstep, "speedup", speedup, f"lockstep.{key}", "command line")
            ls = dataclasses.replace(ls, **{key: speedup})
        if lockstep_timeout_s is not None:
            _check_value(Lockstep, "timeout_s", lockstep_timeout_s, "lockstep.timeout_s",
                         "command line")
            ls = dataclasses.replace(ls, timeout_s=lockstep_timeout_s)
        if lockstep_spin_s is not None:
            _check_value(Lockstep, "spin_s", lockstep_spin_s, "lockstep.spin_s", "command line")
            ls = dataclasses.replace(ls, spin_s=lockstep_spin_s)
        return dataclasses.replace(sc, wind=wind, lockstep=ls)


def _table_of(obj: Any) -> dict[str, Any]:
    """A scenario dataclass as the TOML table :func:`_build` reads (internal fields left out)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        kind, value = f.metadata.get("kind"), getattr(obj, f.name)
        if kind == "internal":
            continue
        if kind == "table":
            out[f.name] = _table_of(value)
        elif kind == "list":
            out[f.name] = [_table_of(item) for item in value]
        else:
            out[f.name] = list(value) if kind == "vec3" else value
    return out


def _fail(source: str, key: str, why: str) -> ScenarioError:
    return ScenarioError(f"{source}: {key}: {why}")


def _check_value(cls: type, name: str, value: Any, key: str, source: str) -> Any:
    """Check one value against its field's metadata; returns it in its canonical type."""
    meta = {f.name: f for f in dataclasses.fields(cls)}[name].metadata
    kind = meta["kind"]
    if kind is bool:
        if not isinstance(value, bool):
            raise _fail(source, key, f"expected true or false, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str) or value not in meta["choices"]:
            raise _fail(source, key, f"expected one of {', '.join(meta['choices'])}, got {value!r}")
        return value
    if kind == "vec3":
        if (not isinstance(value, (list, tuple)) or len(value) != 3
                or not all(_is_number(v) and math.isfinite(v) for v in value)):
            raise _fail(source, key, f"expected a list of 3 numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(source, key, f"expected an integer, got {value!r}")
    elif not _is_number(value) or not math.isfinite(value):
        raise _fail(source, key, f"expected a finite number, got {value!r}")
    lo, hi = meta["lo"], meta["hi"]
    if lo is not None and (value < lo or (meta["lo_open"] and value == lo)):
        raise _fail(source, key, f"{value!r} is out of range ({'>' if meta['lo_open'] else '>='}"
                                 f" {lo} required)")
    if hi is not None and value > hi:
        raise _fail(source, key, f"{value!r} is out of range (<= {hi} required)")
    return kind(value)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _build(cls: type, table: Any, prefix: str, source: str) -> Any:
    """Build dataclass ``cls`` from a TOML table, naming ``prefix.key`` in every error."""
    if not isinstance(table, dict):
        raise _fail(source, prefix, f"expected a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.metadata.get("kind") != "internal"}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise _fail(source, key, f"unknown key (known here: {', '.join(sorted(fields))})")
    values: dict[str, Any] = {}
    for name, value in table.items():
        f = fields[name]
        key = f"{prefix}.{name}" if prefix else name
        kind = f.metadata["kind"]
        if kind == "table":
            values[name] = _build(f.default_factory, value, key, source)
        elif kind == "list":
            if not isinstance(value, list):
                raise _fail(source, key, f"expected an array of tables, got {value!r}")
            values[name] = tuple(_build(f.metadata["item"], item, f"{key}[{i}]", source)
                                 for i, item in enumerate(value))
        else:
            values[name] = _check_value(cls, name, value, key, source)
    return cls(**values)


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse scenario TOML text; errors name ``source`` and the dotted key."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    sc = _build(Scenario, data, "", source)
    _check_rates(sc, source)
    return dataclasses.replace(sc, source=source)


def _check_rates(sc: Scenario, source: str) -> None:
    """Cross-field checks: no message or sensor faster than the physics frames that carry it."""
    fs = sc.physics_rate_hz
    checks = [(f"rates.{f.name}", getattr(sc.rates, f.name)) for f in dataclasses.fields(Rates)]
    checks += [(f"sensors.{s}.rate_hz", getattr(sc.sensors, s).rate_hz)
               for s in ("gnss", "airspeed", "baro", "mag", "attitude")]
    for key, rate in checks:
        if rate > fs:
            raise _fail(source, key, f"{rate} Hz exceeds physics_rate_hz = {fs}")


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load a scenario file (``None``: the built-in defaults, identical to missions/default.toml)."""
    if path is None:
        return Scenario()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror}") from None
    return parse_scenario(text, str(p))


def key_table(cls: type = Scenario, prefix: str = "") -> list[tuple[str, str, str]]:
    """Rows (dotted key, default, description) of every scenario key, for the documentation."""
    rows: list[tuple[str, str, str]] = []
    for f in dataclasses.fields(cls):
        kind = f.metadata.get("kind")
        key = f"{prefix}.{f.name}" if prefix else f.name
        if kind == "internal":
            continue
        if kind == "table":
            rows += key_table(f.default_factory, key)
        elif kind == "list":
            rows += key_table(f.metadata["item"], f"{key}[]")
        else:
            default = f.default
            if isinstance(default, bool):
                text = str(default).lower()
            elif isinstance(default, tuple):
                text = repr(list(default))
            else:
                text = repr(default)
            rows.append((key, text.replace("'", '"'), f.metadata["doc"]))
    return rows
