"""The Aerosonde in JSBSim: one physics frame at a time, state in SI units and radians.

Frames: NED navigation frame; body axes x forward, y right, z down. Wind vectors are the
velocity the air moves WITH (blowing towards), m/s. Controls are normalised as in
``contract/mavlink.py``: [aileron, elevator, rudder] in [-1, 1] in JSBSim's own sense
(+aileron right roll, +elevator trailing edge down, +rudder trailing edge left) and throttle
in [0, 1]; the surfaces deflect at most +/-25 deg (``DEFLECTION_MAX_RAD``).

Speed matters (the bridge runs lockstep as fast as both sides allow), so every property the wrapper
touches each frame is looked up once as a JSBSim property node, and the truth of a frame is a
tuple of Python floats (``FDMState``).
"""
from __future__ import annotations

import math
import operator
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

FT = 0.3048                 #: metres per foot
LBF = 4.4482216152605       #: newtons per pound-force
SLUG = 14.593902937206      #: kilograms per slug
PSF = 47.880258980336       #: pascals per pound per square foot
SLUG_FT3 = 515.3788183931   #: kg/m^3 per slug/ft^3
KELVIN_PER_RANKINE = 5.0 / 9.0

DEFLECTION_MAX_RAD = math.radians(25.0)
#: surface rate limit in flight, rad/s (300 deg/s, a fast hobby-class servo)
SURFACE_RATE_RAD_S = math.radians(300.0)
#: rate limit used while the state is frozen (trim, linearisation, start): surfaces settle in one frame
UNLIMITED_RATE_RAD_S = 1.0e9

#: frames the propeller is given to settle at a frozen state (it settles to 1e-9 in about 60)
SETTLE_FRAMES = 120

PACKAGE_DIR = Path(__file__).resolve().parent
MODEL_NAME = "aerosonde"

_INTEGRATORS = ("simulation/integrator/rate/rotational",
                "simulation/integrator/rate/translational",
                "simulation/integrator/position/rotational",
                "simulation/integrator/position/translational")

_CMD = ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
        "fcs/throttle-cmd-norm")
_POS = ("fcs/left-aileron-pos-rad", "fcs/elevator-pos-rad", "fcs/rudder-pos-rad",
        "fcs/throttle-pos-norm")
_WIND = ("atmosphere/wind-north-fps", "atmosphere/wind-east-fps", "atmosphere/wind-down-fps")

#: every property read by ``state()``, in the order ``_read`` returns them
_READ = (
    "simulation/sim-time-sec",
    "position/lat-geod-rad", "position/long-gc-rad", "position/h-sl-ft",
    "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
    "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
    "velocities/pi-rad_sec", "velocities/qi-rad_sec", "velocities/ri-rad_sec",
    "forces/fbx-total-lbs", "forces/fby-total-lbs", "forces/fbz-total-lbs", "inertia/mass-slugs",
    "velocities/vt-fps", "aero/alpha-rad", "aero/beta-rad",
    "atmosphere/total-wind-north-fps", "atmosphere/total-wind-east-fps",
    "atmosphere/total-wind-down-fps",
    "atmosphere/P-psf", "atmosphere/T-R", "atmosphere/rho-slugs_ft3",
    *_POS,
    "propulsion/engine/propeller-rpm",
)


_call = operator.call
_new_tuple = tuple.__new__            # a named tuple without its __new__'s argument handling
_controls_key = struct.Struct("<4d").pack


def wrap_pi(angle: float) -> float:
    """Angle wrapped into [-pi, pi), rad."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """Quaternion (w, x, y, z) rotating body -> NED for 3-2-1 Euler angles (rad)."""
    return np.array(_quat(phi, theta, psi))


def _quat(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """:func:`euler_to_quat` as four Python floats (the frame loop's form)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def body_to_ned(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation matrix R with v_ned = R @ v_body for 3-2-1 Euler angles (rad)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [-st, sf * ct, cf * ct]])


def _clip4(controls: Sequence[float]) -> list[float]:
    """:func:`clip_controls` as a list of floats."""
    values = [float(x) for x in controls]
    if len(values) != 4 or not all(map(math.isfinite, values)):
        raise ValueError(f"controls must be 4 finite numbers [ail, elev, rud, thr], got {values}")
    a, e, r, t = values
    return [_clip(a, -1.0), _clip(e, -1.0), _clip(r, -1.0), _clip(t, 0.0)]


def _clip(x: float, lo: float) -> float:
    """``x`` clipped to [lo, 1]."""
    return lo if x < lo else 1.0 if x > 1.0 else x


def clip_controls(controls: Sequence[float]) -> np.ndarray:
    """Normalised [ail, elev, rud, thr] clipped to [-1, 1]^3 x [0, 1]; non-finite -> ValueError."""
    return np.array(_clip4(controls))


def _vector(*names: str, doc: str) -> property:
    """A read-only property: the fields ``names`` as a new numpy array on each access."""
    get = operator.attrgetter(*names)
    return property(lambda self: np.array(get(self)), doc=doc)


class FDMState(NamedTuple):
    """One frame of truth. SI units, radians, NED navigation frame, body axes x fwd y right z down.

    Every field is a Python float (the bridge's frame loop reads them 120 times a second, and
    numpy arrays of three cost more to build than the physics step); the vector views
    ``vel_ned``, ``euler``, ``quat``, ``omega_body``, ``accel_body``, ``wind_ned`` and
    ``controls`` are numpy arrays built from those floats on each access."""
    time_s: float
    lat_rad: float
    lon_rad: float
    alt_m: float              #: geodetic altitude above mean sea level, m
    vn: float                 #: inertial (ground) velocity, NED, m/s
    ve: float
    vd: float
    phi: float                #: roll, rad
    theta: float              #: pitch, rad
    psi: float                #: yaw, rad, in [-pi, pi)
    qw: float                 #: quaternion body -> NED (w, x, y, z)
    qx: float
    qy: float
    qz: float
    p: float                  #: inertial body rates, rad/s (what a gyro reads)
    q: float
    r: float
    ax: float                 #: specific force, body axes, m/s^2 (level flight ~ (0, 0, -9.81))
    ay: float
    az: float
    airspeed: float           #: true airspeed, m/s
    alpha: float              #: angle of attack, rad
    beta: float               #: sideslip, rad
    wn: float                 #: total true wind (steady + gust + turbulence), blowing towards, NED, m/s
    we: float
    wd: float
    pressure_pa: float        #: static pressure at the aircraft, Pa
    temperature_k: float      #: static temperature, K
    density: float            #: air density, kg/m^3
    aileron: float            #: applied controls, normalised (contract sense)
    elevator: float
    rudder: float
    throttle: float
    rpm: float                #: propeller speed, rev/min

    vel_ned = _vector("vn", "ve", "vd", doc="(3,) inertial (ground) velocity, NED, m/s")
    euler = _vector("phi", "theta", "psi", doc="(3,) roll, pitch, yaw, rad (yaw in [-pi, pi))")
    quat = _vector("qw", "qx", "qy", "qz", doc="(4,) w, x, y, z, body -> NED")
    omega_body = _vector("p", "q", "r", doc="(3,) p, q, r inertial body rates, rad/s")
    accel_body = _vector("ax", "ay", "az", doc="(3,) specific force, body axes, m/s^2")
    wind_ned = _vector("wn", "we", "wd", doc="(3,) total true wind, NED, blowing towards, m/s")
    controls = _vector("aileron", "elevator", "rudder", "throttle",
                       doc="(4,) applied [aileron, elevator, rudder, throttle], normalised")


@dataclass
class AirState:
    """A rigid-body state to put the FDM into: the air-relative description used by trim and
    linearisation. Body axes; ``vel_air_body`` is the velocity relative to the air mass, m/s;
    ``omega_body`` the body rates, rad/s; ``euler`` roll, pitch, yaw, rad; altitude AMSL, m."""
    lat_rad: float
    lon_rad: float
    alt_m: float
    euler: np.ndarray
    vel_air_body: np.ndarray
    omega_body: np.ndarray


class AerosondeFDM:
    """The packaged Aerosonde JSBSim model stepped at a fixed ``dt`` (s)."""

    def __init__(self, dt: float = 1 / 120, root: str | Path | None = None) -> None:
        os.environ.setdefault("JSBSIM_DEBUG", "0")  # no start-up banner on stdout
        import jsbsim  # heavy import kept out of module import

        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.dt = float(dt)
        self.root = Path(root) if root is not None else PACKAGE_DIR
        self.exec = jsbsim.FGFDMExec(str(self.root), None)
        self.exec.set_debug_level(0)
        if not self.exec.load_model(MODEL_NAME):
            raise RuntimeError(f"JSBSim could not load {MODEL_NAME} from {self.root}")
        self.exec.set_dt(self.dt)
        pm = self.exec.get_property_manager()
        self._read = [self._node(pm, name).get_double_value for name in _READ]
        self._cmd_nodes = [self._node(pm, name) for name in _CMD]
        self._wind_nodes = [self._node(pm, name) for name in _WIND]
        self._rate_node = self._node(pm, "fcs/surface-rate-limit-rad_sec")
        self._rate_node.set_double_value(SURFACE_RATE_RAD_S)
        self._integrator_modes = [self.exec[name] for name in _INTEGRATORS]
        self._steady_wind = np.zeros(3)
        self._controls = np.array([0.0, 0.0, 0.0, 0.0])
        self._controls_key: bytes | None = None   # the last input applied, packed (set_controls)
        self.exec["propulsion/set-running"] = -1

    @staticmethod
    def _node(pm, name: str):
        node = pm.get_node(name)
        if node is None:
            raise RuntimeError(f"JSBSim property {name!r} not found in the Aerosonde model")
        return node

    # ------------------------------------------------------------------ inputs
    def set_controls(self, controls: Sequence[float]) -> None:
        """Normalised [aileron, elevator, rudder, throttle] (contract sense), clipped.

        Inputs bit for bit equal to the last ones applied are not written again (a held
        command repeats 5 frames of 6): the command properties are inputs of the flight
        control channels only, written by nothing but this method, so JSBSim sees the same
        values either way."""
        try:
            key = _controls_key(*controls)
        except (struct.error, TypeError):
            key = None                       # not 4 numbers: _clip4 says what is wrong
        if key is not None and key == self._controls_key:
            return
        c = _clip4(controls)
        self._controls = c
        for node, value in zip(self._cmd_nodes, c):
            node.set_double_value(value)
        self._controls_key = key

    def set_steady_wind_ned(self, wind_ned: Sequence[float]) -> None:
        """Steady wind, NED, the velocity the air moves with (blowing towards), m/s."""
        w = np.asarray(wind_ned, dtype=float).reshape(3)
        if not np.all(np.isfinite(w)):
            raise ValueError(f"wind must be finite, got {w.tolist()}")
        self._steady_wind = w
        for node, value in zip(self._wind_nodes, w):
            node.set_double_value(float(value) / FT)

    @property
    def steady_wind_ned(self) -> np.ndarray:
        return self._steady_wind.copy()

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """Advance one physics frame of ``dt`` seconds."""
        self.exec.run()

    def state(self) -> FDMState:
        """The truth after the last frame, SI and radians (see ``FDMState``)."""
        (t, lat, lon, h, vn, ve, vd, phi, theta, psi, p, q, r, fx, fy, fz, mass, vt, alpha, beta,
         wn, we, wd, pres, temp, rho, ail, elev, rud, thr, rpm) = map(_call, self._read)
        psi = wrap_pi(psi)
        fm = FT / mass
        d = 1.0 / DEFLECTION_MAX_RAD
        return _new_tuple(FDMState, (
            t, lat, lon, h * FT, vn * FT, ve * FT, vd * FT, phi, theta, psi, *_quat(phi, theta, psi),
            p, q, r, fx * fm, fy * fm, fz * fm, vt * FT, alpha, beta, wn * FT, we * FT, wd * FT,
            pres * PSF, temp * KELVIN_PER_RANKINE, rho * SLUG_FT3, ail * d, elev * d, rud * d, thr,
            rpm))

    # ------------------------------------------------------------------ state setting
    def initialise(self, lat_deg: float, lon_deg: float, alt_m: float, airspeed: float,
                   heading_rad: float, wind_ned: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Level, wings-level start at ``airspeed`` (m/s, along body x, alpha = 0) on
        ``heading_rad``, with the current controls; sim time reset to 0. Not trimmed: use
        ``sim_bridge.trim.start_trimmed`` for a steady start."""
        s = AirState(lat_rad=math.radians(lat_deg), lon_rad=math.radians(lon_deg), alt_m=alt_m,
                     euler=np.array([0.0, 0.0, heading_rad]),
                     vel_air_body=np.array([airspeed, 0.0, 0.0]), omega_body=np.zeros(3))
        self.put_state(s, self._controls, wind_ned, settle_frames=SETTLE_FRAMES)
        self.exec.set_sim_time(0.0)

    def put_state(self, s: AirState, controls: Sequence[float], wind_ned: Sequence[float],
                  settle_frames: int = 0) -> None:
        """Put the aircraft into rigid-body state ``s`` with ``controls`` and steady
        ``wind_ned`` (m/s, blowing towards). The surfaces are set in place and the propeller is
        run ``settle_frames`` frames (at least one) with the rigid body frozen; the state is then
        set again, because a frozen body stays put in inertial space while the Earth turns
        under it. Simulation time is left where it was."""
        wind = np.asarray(wind_ned, dtype=float).reshape(3)
        time_s = self.exec.get_sim_time()
        self.set_controls(controls)
        self._initial_conditions(s, wind)
        self.freeze(True)
        for _ in range(max(1, int(settle_frames))):
            self.exec.run()
        self.freeze(False)
        self._initial_conditions(s, wind)
        self.exec.set_sim_time(time_s)

    def _initial_conditions(self, s: AirState, wind: np.ndarray) -> None:
        """JSBSim initial conditions for ``s`` in steady ``wind`` (NED, m/s), then ``run_ic``.
        ``run_ic`` keeps the propeller speed and the surface positions and sets the wind to the
        horizontal initial-condition wind; a vertical component is added after it, with frames
        of zero length so every derived quantity sees it (alpha-dot, which JSBSim takes from
        the previous frame's accelerations, converges by a factor of about 1e-3 a frame)."""
        ex = self.exec
        r_bn = body_to_ned(*s.euler)
        vel_ground_body = np.asarray(s.vel_air_body, dtype=float) + r_bn.T @ wind
        ex["ic/lat-geod-rad"] = s.lat_rad
        ex["ic/long-gc-rad"] = s.lon_rad
        ex["ic/h-sl-ft"] = s.alt_m / FT
        ex["ic/phi-rad"], ex["ic/theta-rad"], ex["ic/psi-true-rad"] = (float(a) for a in s.euler)
        ex["ic/u-fps"], ex["ic/v-fps"], ex["ic/w-fps"] = (float(a) / FT for a in vel_ground_body)
        ex["ic/p-rad_sec"], ex["ic/q-rad_sec"], ex["ic/r-rad_sec"] = (float(a) for a in s.omega_body)
        ex["ic/vw-mag-fps"] = math.hypot(wind[0], wind[1]) / FT
        ex["ic/vw-dir-deg"] = math.degrees(math.atan2(wind[1], wind[0]))  # blowing towards
        ex.run_ic()
        self.set_steady_wind_ned(wind)
        if wind[2] != 0.0:
            ex.suspend_integration()
            for _ in range(3):
                ex.run()
            ex.resume_integration()

    def freeze(self, frozen: bool) -> None:
        """Freeze (or release) the rigid body: integrators off and surfaces unlimited in rate
        while frozen, so the propeller and the surfaces settle at a fixed state."""
        for name, mode in zip(_INTEGRATORS, self._integrator_modes):
            self.exec[name] = 0 if frozen else mode
        self._rate_node.set_double_value(UNLIMITED_RATE_RAD_S if frozen else SURFACE_RATE_RAD_S)


def aircraft_files(root: str | Path | None = None) -> list[Path]:
    """The XML files that define the aircraft (airframe, engine, propeller, systems), sorted."""
    base = Path(root) if root is not None else PACKAGE_DIR
    files = [*base.glob("aircraft/**/*.xml"), *base.glob("engine/*.xml"), *base.glob("systems/*.xml")]
    return sorted(files, key=lambda p: p.relative_to(base).as_posix())


def aircraft_hash(root: str | Path | None = None) -> str:
    """sha256 over the aircraft XML files (relative path and bytes of each), hex."""
    import hashlib

    base = Path(root) if root is not None else PACKAGE_DIR
    h = hashlib.sha256()
    for path in aircraft_files(base):
        h.update(path.relative_to(base).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()
