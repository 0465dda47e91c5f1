"""Guidance: the middle layer of the thesis's three-layer control (11.2), between the planned path
and the autopilot. Pure classes and functions, SI units.

Frames: positions (north, east) metres in the local frame about home (``companion.flight.geo``),
altitudes metres AMSL (up positive; the climb rate is d(altitude)/dt, so -w_down); velocities and
wind (north, east) m/s, the wind being the air mass's velocity over ground (where it blows *to*);
angles in radians, headings and courses from north clockwise, bank positive right wing down.

- Lateral (11.2.2): pursuit of a point ``L`` metres ahead on the path. The commanded lateral
  acceleration is the L1 law a = 2 Vg^2 sin(eta) / d (eta: angle from the ground velocity to the
  line of sight to the point, d its distance; Park, Deyst and How 2004), which on a circle of
  radius R with the point on it is exactly Vg^2 / R, so arcs are flown without a feed-forward term.
  The commanded course (line of sight) becomes a commanded heading through the wind triangle
  (``wind_correction``); the bank reference is tan(phi) = a / (g cos(chi - psi)), clipped to the
  bank limit, and the yaw-rate reference of that coordinated turn is g tan(phi) / Va.
- Longitudinal (11.2.1): the altitude of the leg being flown is approached along a reference with
  bounded climb and sink rates (also bounded by a flight-path angle, Va sin(gamma_max), and by
  a margin times what the aircraft climbs at full throttle and sinks at idle at the commanded
  airspeed: :class:`ClimbEnvelope`) and bounded vertical acceleration, so the step between
  waypoint altitudes becomes a flyable climb or descent; outputs the altitude and climb-rate
  references.
- Speed (11.2.3): DO_CHANGE_SPEED type 0 holds airspeed; type 1 holds groundspeed along the current
  course, converted to the airspeed that gives it in the current wind (``airspeed_for_groundspeed``),
  clipped to the airspeed envelope.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

from companion.flight.dubins import G, TWO_PI, Path, cross_track_of, wrap_pi
from companion.flight.planner import GROUNDSPEED, Leg, MissionPlan, SpeedConfig, SpeedSetting

PI = math.pi


# ---------------------------------------------------------------------------------------------
# the wind triangle


@dataclass(frozen=True)
class WindTriangle:
    """Heading (rad), ground speed (m/s) and wind correction angle psi - chi (rad) for a course;
    ``feasible`` False when the crosswind exceeds the airspeed (the heading then points into the
    wind's cross component and the course cannot be held)."""
    heading: float
    groundspeed: float
    wca: float
    feasible: bool


def _wind_components(course: float, wind: tuple[float, float]) -> tuple[float, float]:
    """Wind along the course and to its right (m/s)."""
    c, s = math.cos(course), math.sin(course)
    return wind[0] * c + wind[1] * s, -wind[0] * s + wind[1] * c


def _wca(course: float, airspeed: float, wind: tuple[float, float]) -> tuple[float, float, float]:
    """(wind correction angle psi - chi rad, wind along the course m/s, crosswind / airspeed)
    of :func:`wind_correction`."""
    w_along, w_right = _wind_components(course, wind)
    ratio = w_right / airspeed
    return -math.asin(max(-1.0, min(1.0, ratio))), w_along, ratio


def wind_correction(course: float, airspeed: float, wind: tuple[float, float]) -> WindTriangle:
    """Heading that makes good ``course`` at ``airspeed`` in ``wind`` (north, east m/s).

    Air velocity Va (cos psi, sin psi) plus wind must point along chi: the crosswind w_r (to the
    right of the course) is cancelled by Va sin(psi - chi) = -w_r, so psi = chi - asin(w_r / Va),
    and the ground speed is Vg = Va cos(psi - chi) + w_along.
    """
    wca, w_along, ratio = _wca(course, airspeed, wind)
    return WindTriangle(wrap_pi(course + wca), airspeed * math.cos(wca) + w_along, wca,
                        abs(ratio) <= 1.0)


def airspeed_for_groundspeed(groundspeed: float, course: float, wind: tuple[float, float]) -> float:
    """Airspeed (m/s) that gives ``groundspeed`` along ``course`` in ``wind``: the air velocity is
    the ground velocity minus the wind, |Vg u(chi) - W| = sqrt((Vg - w_along)^2 + w_right^2)."""
    w_along, w_right = _wind_components(course, wind)
    return math.hypot(groundspeed - w_along, w_right)


# ---------------------------------------------------------------------------------------------
# lateral


@dataclass(frozen=True)
class LateralConfig:
    """``lookahead_time`` s and ``min_lookahead`` m set L = max(min, Vg * time); ``bank_limit``
    rad (keep it above the planner's); ``search_ahead`` m bounds how far progress may jump."""
    lookahead_time: float = 3.0
    min_lookahead: float = 40.0
    bank_limit: float = math.radians(30.0)
    search_ahead: float = 300.0
    g: float = G


@dataclass(slots=True)
class LateralCommand:
    """One lateral guidance output (see the module docstring for frames and signs). Read-only
    by convention: not frozen, as a frozen dataclass of 12 fields takes 2.5 us longer to make
    (every control step makes one)."""
    s: float  # along-track progress, m
    cross_track: float  # m, + right of the path
    course: float  # commanded course over ground (line of sight to the point ahead), rad
    heading: float  # commanded heading from the wind triangle, rad
    bank: float  # bank reference, rad, bank-limited
    yaw_rate: float  # yaw-rate reference g tan(bank) / Va, rad/s
    lateral_accel: float  # commanded, before the bank limit, m/s^2
    target: tuple[float, float]  # the pursued point (north, east) m
    path_heading: float  # tangent heading of the path at s, rad
    wca: float  # wind correction angle, rad
    path_point: tuple[float, float]  # the path point at s (north, east) m
    path_curvature: float  # signed curvature of the path at s, 1/m (+ right turn)


class LateralGuidance:
    """Pursuit of a point ahead on ``path``; keeps the progress ``s`` between calls."""

    def __init__(self, path: Path, config: LateralConfig = LateralConfig(), s: float | None = None):
        self.path = path
        self.config = config
        self.s = s

    def update(self, position: tuple[float, float], ground_velocity: tuple[float, float],
               airspeed: float, wind: tuple[float, float]) -> LateralCommand:
        """Command for the aircraft at ``position`` moving at ``ground_velocity`` (north, east)."""
        cfg, path = self.config, self.path
        vg = max(math.hypot(*ground_velocity), 1.0)
        lookahead = max(cfg.min_lookahead, cfg.lookahead_time * vg)
        s = path.closest(position, self.s, behind=0.0, ahead=cfg.search_ahead) \
            if self.s is not None else path.closest(position)
        self.s = s
        target = path.point(s + lookahead)                 # path.lookahead(s, lookahead)
        dn, de = target[0] - position[0], target[1] - position[1]
        dist = max(math.hypot(dn, de), 1e-3)
        los = math.atan2(de, dn)
        eta = (los - math.atan2(ground_velocity[1], ground_velocity[0]) + PI) % TWO_PI - PI  # wrap_pi
        accel = 2.0 * vg * vg * math.sin(eta) / dist
        wca = _wca(los, airspeed, wind)[0]
        bank = math.atan(accel / (cfg.g * max(math.cos(wca), 0.2)))
        bank = max(-cfg.bank_limit, min(cfg.bank_limit, bank))
        n, e, path_heading, curvature = path.point_heading(s)
        return LateralCommand(s=s, cross_track=cross_track_of(position, n, e, path_heading),
                              course=los, heading=(los + wca + PI) % TWO_PI - PI, bank=bank,
                              yaw_rate=cfg.g * math.tan(bank) / max(airspeed, 1.0),
                              lateral_accel=accel, target=target, path_heading=path_heading,
                              wca=wca, path_point=(n, e), path_curvature=curvature)


# ---------------------------------------------------------------------------------------------
# longitudinal


@dataclass(frozen=True)
class ClimbEnvelope:
    """The aircraft's climb rates at constant true airspeed: the steady, straight, wings-level
    climb rate (m/s, up positive) at throttle 0 (negative: the idle glide's sink) and at full
    throttle over ``airspeed`` (m/s, increasing). The idle glide is not the steepest descent
    the model can fly (its motor brakes the propeller: 2.36 m/s of sink at throttle 0.3 against
    1.60 at 0, at 23 m/s), but the one a throttle law monotonic in thrust can count on. From the linear-model file's
    ``climb_performance`` record (:meth:`from_model`; ``mpflight linearize`` finds it with
    JSBSim trims at fixed throttle); the companion knows the aircraft through that file only."""
    airspeed: tuple[float, ...]
    idle_climb_rate: tuple[float, ...]
    full_throttle_climb_rate: tuple[float, ...]

    @classmethod
    def from_model(cls, model) -> "ClimbEnvelope | None":
        """The envelope of a ``contract.linear_model.LinearModel`` (None if it has no record)."""
        rec = model.climb_performance()
        if rec is None:
            return None
        return cls(tuple(rec["airspeed"]), tuple(rec["idle_climb_rate"]),
                   tuple(rec["full_throttle_climb_rate"]))

    def rates(self, airspeed: float) -> tuple[float, float]:
        """(full-throttle climb rate, idle sink rate) in m/s at ``airspeed`` (m/s), linearly
        interpolated, the table's end values beyond its ends; each at least 0."""
        v = self.airspeed
        if airspeed <= v[0] or len(v) == 1:
            i, f = 0, 0.0
        elif airspeed >= v[-1]:
            i, f = len(v) - 2, 1.0
        else:
            i = bisect.bisect_right(v, airspeed) - 1
            f = (airspeed - v[i]) / (v[i + 1] - v[i])
        j = min(i + 1, len(v) - 1)
        climb = self.full_throttle_climb_rate[i] * (1 - f) + self.full_throttle_climb_rate[j] * f
        idle = self.idle_climb_rate[i] * (1 - f) + self.idle_climb_rate[j] * f
        return max(climb, 0.0), max(-idle, 0.0)


@dataclass(frozen=True)
class LongitudinalConfig:
    """Climb/sink rate limits (m/s), flight-path angle limit (rad), vertical acceleration
    (m/s^2); with an ``envelope``, the climb and sink rates are also held to ``envelope_margin``
    times the aircraft's full-throttle climb and idle sink at the commanded airspeed (0.9:
    1.44 m/s of sink at 23 m/s, where the throttle is near 0.65, so the autopilot keeps
    throttle to take off and the idle end still sinks faster; docs/flightstack.md), the climb
    limit never below ``min_climb_rate`` (at 30 m/s and more the envelope's climb is 0.3 m/s or
    nothing: a higher leg is still climbed to, trading some airspeed, as TECS does)."""
    max_climb_rate: float = 2.5
    max_sink_rate: float = 2.5
    max_flight_path_angle: float = math.radians(6.0)
    max_vertical_accel: float = 0.5
    envelope: ClimbEnvelope | None = None
    envelope_margin: float = 0.9
    min_climb_rate: float = 0.5


@dataclass
class AltitudeReference:
    """Rate- and acceleration-limited altitude reference (AMSL m) towards a target altitude.

    The climb rate approaches sign(e) min(rate limit, sqrt(2 a |e|)) (e: target minus reference)
    at most ``a`` per second, so the reference starts and stops climbing smoothly and arrives
    without overshoot. The acceleration limit holds at every step; so does the rate limit,
    except that a rate above a limit just lowered (a new commanded airspeed) brakes to it at
    ``a`` instead of being cut in one step.
    """
    altitude: float
    climb_rate: float = 0.0
    config: LongitudinalConfig = field(default_factory=LongitudinalConfig)

    def limits(self, airspeed: float) -> tuple[float, float]:
        """(climb, sink) rate limits in m/s at ``airspeed`` (m/s, the commanded one), both
        positive: the configured rates, Va sin(gamma_max), and with an envelope the margin
        times what the aircraft climbs at full throttle and sinks at idle at that airspeed
        (a steeper descent than the idle glide's is flown by gaining airspeed), the climb limit
        not below ``min_climb_rate`` (nor above the others)."""
        cfg = self.config
        by_angle = airspeed * math.sin(cfg.max_flight_path_angle)
        up, down = min(cfg.max_climb_rate, by_angle), min(cfg.max_sink_rate, by_angle)
        if cfg.envelope is not None:
            climb, sink = cfg.envelope.rates(airspeed)
            up = min(up, max(cfg.envelope_margin * climb, cfg.min_climb_rate))
            down = min(down, cfg.envelope_margin * sink)
        return up, down

    def update(self, target: float, dt: float, airspeed: float) -> tuple[float, float]:
        """Advance by ``dt`` s towards ``target``, the rate limits taken at ``airspeed`` (m/s,
        the commanded one: :meth:`limits`); returns (altitude, climb rate) references."""
        up, down = self.limits(airspeed)
        a = self.config.max_vertical_accel
        err = target - self.altitude
        # the rate from which braking at a stops exactly at the target, one step's travel allowed
        brake = math.sqrt(2.0 * a * abs(err) + (a * dt / 2) ** 2) - a * dt / 2
        desired = math.copysign(min(brake, up if err > 0 else down), err)
        step = max(-a * dt, min(a * dt, desired - self.climb_rate))
        rate = self.climb_rate + step      # desired is within the limits: no cut needed
        new_alt = self.altitude + rate * dt
        if (target - new_alt) * err <= 0:  # arrives within this step: stop on the target,
            new_alt = target  # and brake the rate within the acceleration limit
            rate = math.copysign(max(abs(self.climb_rate) - a * dt, 0.0), self.climb_rate)
        self.altitude, self.climb_rate = new_alt, rate
        return new_alt, rate


# ---------------------------------------------------------------------------------------------
# speed


def airspeed_reference(speed: SpeedSetting, course: float, wind: tuple[float, float],
                       altitude: float, config: SpeedConfig = SpeedConfig()) -> float:
    """Airspeed (m/s) to fly for the hold ``speed``: its airspeed, or the airspeed that holds its
    groundspeed along ``course`` in ``wind``; clipped to the envelope at ``altitude`` (m AMSL)."""
    va = speed.speed
    if speed.kind == GROUNDSPEED:
        va = airspeed_for_groundspeed(speed.speed, course, wind)
    return config.clip(va, altitude)


# ---------------------------------------------------------------------------------------------
# all three on a planned mission


@dataclass(frozen=True)
class GuidanceConfig:
    lateral: LateralConfig = LateralConfig()
    longitudinal: LongitudinalConfig = LongitudinalConfig()
    speed: SpeedConfig = SpeedConfig()


@dataclass(slots=True)
class GuidanceOutput:
    """Setpoints for the autopilot, and mission progress (read-only by convention, not frozen
    for speed, as :class:`LateralCommand`)."""
    lateral: LateralCommand
    altitude: float  # reference, m AMSL
    climb_rate: float  # reference, m/s (up positive)
    airspeed: float  # reference, m/s
    leg: Leg  # the leg being flown
    reached: tuple[int, ...]  # mission item indices whose legs ended since the last update


class MissionGuidance:
    """Lateral, longitudinal and speed guidance on a ``MissionPlan``; ``replace_plan`` after a
    replan. Items count as reached when the progress passes their leg's end."""

    def __init__(self, plan: MissionPlan, altitude: float, config: GuidanceConfig = GuidanceConfig()):
        self.config = config
        self.altitude_ref = AltitudeReference(altitude, config=config.longitudinal)
        self.replace_plan(plan)

    def replace_plan(self, plan: MissionPlan) -> None:
        """Fly ``plan`` from its start (plans start at the aircraft, so progress starts at 0; a
        global closest-point search could land on a later pass near the same place, e.g. RTL)."""
        self.plan = plan
        self.lateral = LateralGuidance(plan.path, self.config.lateral, s=0.0)
        self._leg = 0

    def update(self, dt: float, position: tuple[float, float], ground_velocity: tuple[float, float],
               airspeed: float, wind: tuple[float, float],
               speed: SpeedSetting | None = None) -> GuidanceOutput:
        """One guidance step of ``dt`` s (see the module docstring for frames). ``speed``: a
        hold that replaces the legs' own (a GCS's DO_CHANGE_SPEED); the climb and sink limits
        are taken at the airspeed it gives."""
        lat = self.lateral.update(position, ground_velocity, airspeed, wind)
        reached = []
        while self._leg < len(self.plan.legs) - 1 and lat.s >= self.plan.legs[self._leg].s_end:
            reached.append(self.plan.legs[self._leg].item_index)
            self._leg += 1
        leg = self.plan.legs[self._leg]
        va = airspeed_reference(leg.speed if speed is None else speed, lat.course, wind,
                                self.altitude_ref.altitude, self.config.speed)
        alt, climb = self.altitude_ref.update(leg.altitude, dt, va)
        return GuidanceOutput(lat, alt, climb, va, leg, tuple(reached))
