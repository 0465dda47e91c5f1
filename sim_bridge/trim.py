"""Project-side trim of the Aerosonde for steady, wings-level, level flight.

JSBSim's own FGTrim fails with a real propeller (its engine-settling step is fixed at 0.5 s);
here the rigid body is frozen (integrators off), the propeller is left to settle at each
candidate, and scipy's bounded least squares solves for zero body accelerations (controls
within their limits, so an unreachable condition ends as ``converged=False`` at the limit):

    unknowns  z = (alpha, beta, elevator, aileron, rudder, throttle)
    residual  r(z) = (u_dot, v_dot, w_dot, p_dot, q_dot, r_dot) = 0

with phi = 0 and theta = alpha (zero climb relative to the air: for phi = 0 the air-relative
climb angle is theta - atan(w/u) = theta - alpha). Airspeed is true airspeed, altitude AMSL,
wind the NED velocity the air moves with. The thesis linearises about such a point (eq. 3.1).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim_bridge.fdm import FT, SETTLE_FRAMES, AerosondeFDM, AirState, clip_controls

_ACCELS = ("accelerations/udot-ft_sec2", "accelerations/vdot-ft_sec2",
           "accelerations/wdot-ft_sec2", "accelerations/pdot-rad_sec2",
           "accelerations/qdot-rad_sec2", "accelerations/rdot-rad_sec2")
#: residual tolerance: body accelerations below 1e-6 m/s^2 and rad/s^2
TOLERANCE = 1e-6
#: bounds of the unknowns (alpha, beta rad; controls normalised) and their typical sizes
_LOWER = np.array([-0.3, -0.5, -1.0, -1.0, -1.0, 0.0])
_UPPER = np.array([0.5, 0.5, 1.0, 1.0, 1.0, 1.0])
_SCALE = np.array([0.05, 0.01, 0.1, 0.01, 0.01, 0.1])


@dataclass
class TrimPoint:
    """A trimmed flight condition. SI units, radians; controls normalised as in the contract."""
    airspeed: float           #: true airspeed, m/s
    altitude: float           #: AMSL, m
    alpha: float
    theta: float
    beta: float
    phi: float
    controls: np.ndarray      #: (4,) [aileron, elevator, rudder, throttle]
    rpm: float
    wind_ned: np.ndarray      #: (3,) steady wind, blowing towards, m/s
    heading: float            #: psi, rad
    residual: float           #: max |body acceleration| at the solution, m/s^2 or rad/s^2
    converged: bool
    evaluations: int
    accelerations: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def air_state(self, lat_rad: float = 0.0, lon_rad: float = 0.0) -> AirState:
        """The trimmed rigid-body state at a position."""
        return AirState(lat_rad=lat_rad, lon_rad=lon_rad, alt_m=self.altitude,
                        euler=np.array([self.phi, self.theta, self.heading]),
                        vel_air_body=air_velocity_body(self.airspeed, self.alpha, self.beta),
                        omega_body=np.zeros(3))


def air_velocity_body(airspeed: float, alpha: float, beta: float) -> np.ndarray:
    """Body-axis velocity relative to the air, m/s: V (cos a cos b, sin b, sin a cos b)."""
    return airspeed * np.array([math.cos(alpha) * math.cos(beta), math.sin(beta),
                                math.sin(alpha) * math.cos(beta)])


def body_accelerations(fdm: AerosondeFDM) -> np.ndarray:
    """(u_dot, v_dot, w_dot) m/s^2 and (p_dot, q_dot, r_dot) rad/s^2 of the last frame."""
    a = np.array([fdm.exec[name] for name in _ACCELS])
    a[:3] *= FT
    return a


def evaluate(fdm: AerosondeFDM, state: AirState, controls, wind_ned,
             settle_frames: int = SETTLE_FRAMES // 2) -> np.ndarray:
    """Body accelerations at a frozen state with the propeller settled (see ``body_accelerations``)."""
    fdm.put_state(state, controls, wind_ned, settle_frames=settle_frames)
    return body_accelerations(fdm)


def trim(airspeed: float = 23.0, altitude: float = 1000.0, wind_ned=(0.0, 0.0, 0.0),
         heading_rad: float = 0.0, dt: float = 1 / 120,
         fdm: AerosondeFDM | None = None, lat_deg: float = 0.0) -> TrimPoint:
    """Trim for wings-level level flight at ``airspeed`` (m/s TAS) and ``altitude`` (m AMSL)
    in steady ``wind_ned`` (m/s), heading ``heading_rad``, at latitude ``lat_deg`` (JSBSim's
    gravity grows by 0.3% from the equator to 47 deg, so trim where you will fly for a start
    without a slow climb or sink). See the module docstring."""
    from scipy.optimize import least_squares

    if not (airspeed > 0 and math.isfinite(airspeed) and math.isfinite(altitude)):
        raise ValueError(f"trim needs a positive airspeed and a finite altitude, got "
                         f"{airspeed} m/s, {altitude} m")
    fdm = fdm or AerosondeFDM(dt=dt)
    wind = np.asarray(wind_ned, dtype=float).reshape(3)
    count = [0]

    def state_of(z):
        return AirState(lat_rad=math.radians(lat_deg), lon_rad=0.0,
                        alt_m=altitude, euler=np.array([0.0, z[0], heading_rad]),
                        vel_air_body=air_velocity_body(airspeed, z[0], z[1]),
                        omega_body=np.zeros(3))

    def residual(z):
        count[0] += 1
        return evaluate(fdm, state_of(z), z[2:], wind)

    z0 = np.array([0.1, 0.0, -0.35, 0.0, 0.0, 0.75])
    fdm.put_state(state_of(z0), z0[2:], wind, settle_frames=SETTLE_FRAMES)
    sol = least_squares(residual, z0, bounds=(_LOWER, _UPPER), x_scale=_SCALE,
                        xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=200)
    z = sol.x
    acc = residual(z)
    res = float(np.max(np.abs(acc)))
    controls = clip_controls(z[2:])
    converged = bool(res < TOLERANCE)
    return TrimPoint(airspeed=float(airspeed), altitude=float(altitude), alpha=float(z[0]),
                     theta=float(z[0]), beta=float(z[1]), phi=0.0, controls=controls,
                     rpm=float(fdm.state().rpm), wind_ned=wind, heading=float(heading_rad),
                     residual=res, converged=converged, evaluations=count[0], accelerations=acc)


def start_trimmed(fdm: AerosondeFDM, tp: TrimPoint, lat_deg: float, lon_deg: float) -> None:
    """Put ``fdm`` into the trimmed state ``tp`` at (lat_deg, lon_deg), heading ``tp.heading``,
    propeller settled, surfaces and throttle at the trim controls, steady wind ``tp.wind_ned``;
    simulation time 0."""
    fdm.put_state(tp.air_state(math.radians(lat_deg), math.radians(lon_deg)), tp.controls,
                  tp.wind_ned, settle_frames=SETTLE_FRAMES)
    fdm.exec.set_sim_time(0.0)


def steady_climb(airspeed: float, throttle: float, tp: TrimPoint,
                 fdm: AerosondeFDM) -> tuple[float, bool]:
    """Climb rate (m/s, up positive; negative: a sink) of steady, straight, wings-level flight
    at ``airspeed`` (m/s TAS) and fixed ``throttle`` (0..1) at ``tp``'s altitude in calm air:
    the flight-path angle gamma, alpha and the elevator solve u_dot = w_dot = q_dot = 0 with
    theta = alpha + gamma, the climb rate being V sin(gamma) (the energy balance
    (T - D) V / (m g) at constant airspeed, found by JSBSim's forces). Aileron and rudder stay
    at ``tp``'s. Returns (climb rate, converged)."""
    from scipy.optimize import least_squares

    def state_of(z):
        return AirState(lat_rad=0.0, lon_rad=0.0, alt_m=tp.altitude,
                        euler=np.array([0.0, z[0] + z[2], 0.0]),
                        vel_air_body=air_velocity_body(airspeed, z[0], 0.0),
                        omega_body=np.zeros(3))

    def residual(z):
        controls = [tp.controls[0], z[1], tp.controls[2], throttle]
        return evaluate(fdm, state_of(z), controls, np.zeros(3))[[0, 2, 4]]

    z0 = np.array([tp.alpha, tp.controls[1], 0.0])
    sol = least_squares(residual, z0, bounds=([-0.3, -1.0, -0.5], [0.5, 1.0, 0.5]),
                        x_scale=[0.05, 0.1, 0.05], xtol=1e-14, ftol=1e-14, gtol=1e-14,
                        max_nfev=200)
    res = float(np.max(np.abs(residual(sol.x))))
    return float(airspeed * math.sin(sol.x[2])), res < TOLERANCE


#: airspeeds (m/s) of the climb-performance table: below 22 m/s the trims do not converge
CLIMB_TABLE_AIRSPEEDS = tuple(float(v) for v in range(22, 36))


def climb_performance(altitude: float, fdm: AerosondeFDM,
                      airspeeds=CLIMB_TABLE_AIRSPEEDS) -> dict:
    """The steady climb rates at idle and at full throttle (``steady_climb``) at ``altitude``
    over ``airspeeds``, keeping the airspeeds where both converge (below 22 m/s the
    elevator cannot hold the angle of attack): the record the linear-model file carries as
    ``meta["climb_performance"]`` (``contract.linear_model``), from which guidance limits its
    climb and sink rates. Each airspeed starts from its level trim."""
    table = {"altitude": float(altitude), "airspeed": [], "idle_climb_rate": [],
             "full_throttle_climb_rate": []}
    for v in airspeeds:
        tp = trim(v, altitude, fdm=fdm)
        idle, ok_idle = steady_climb(v, 0.0, tp, fdm)
        full, ok_full = steady_climb(v, 1.0, tp, fdm)
        if ok_idle and ok_full:
            table["airspeed"].append(float(v))
            table["idle_climb_rate"].append(idle)
            table["full_throttle_climb_rate"].append(full)
    return table
