"""Mission -> flyable path: the path-planning layer of the thesis's three-layer control (11.1).

The mission is first *sequenced* as the aircraft will fly it (DO_JUMP loops unrolled with their
repeat counts, DO_CHANGE_SPEED applied to the legs after it), then each navigation item becomes a
leg of Dubins segments in the local north/east frame about home (``companion.flight.geo``):

- NAV_WAYPOINT: a Dubins path to the waypoint. The headings at the waypoints of a run (up to the
  next loiter) are chosen together to make the run shortest (``choose_headings``: dynamic
  programming over the bisector of the legs in and out, the legs' directions and 12 evenly spaced
  headings); the bisector alone forces loops when the turn radius is large against the legs.
- NAV_LOITER_TURNS / NAV_LOITER_TIME / NAV_LOITER_UNLIM: a turn and a tangent line onto the loiter
  circle (radius |param3|, clockwise when param3 >= 0, as MAVLink says; enlarged to the minimum turn
  radius), then param1 full turns, or param1 seconds at the commanded speed (an estimate: the time
  itself is for the mission executor to keep), or an endless circle.
- NAV_RETURN_TO_LAUNCH: a Dubins path to home, then an endless circle that passes over home.
- After the last item (when it is neither RTL nor LOITER_UNLIM), an endless circle through the
  last waypoint.

Each leg is planned with the minimum turn radius of its commanded speed in the current wind
(``dubins.min_turn_radius``). In groundspeed mode the commanded groundspeed Vg plays the airspeed's
part, R = (Vg + |W|)^2 / (g tan(phi_max)); that bounds the exact requirement Vg * sqrt(Vg^2 + W^2)
/ (g tan(phi_max)) of a crosswind turn at held groundspeed. An item counts as reached at the end of
its leg (``Leg.s_end``). Altitudes are AMSL metres; RTL keeps the previous target altitude.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from companion.flight.dubins import (G, Arc, Path, Pose, circle_entry, dubins_length,
                                     dubins_shortest, min_turn_radius, wrap_pi)
from companion.flight.geo import LocalFrame
from companion.mission import (DO_CHANGE_SPEED, DO_JUMP, NAV_LOITER_TIME, NAV_LOITER_TURNS,
                               NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH, Mission, MissionItem)
from contract.atmosphere import isa_density

AIRSPEED, GROUNDSPEED = "airspeed", "groundspeed"


@dataclass(frozen=True)
class SpeedSetting:
    """A speed hold (thesis 11.2.3): ``kind`` AIRSPEED or GROUNDSPEED, ``speed`` in m/s."""
    kind: str
    speed: float


@dataclass(frozen=True)
class SpeedConfig:
    """The airspeed envelope (m/s, true airspeed) guidance commands and the planner plans turns
    at (the parameters AIRSPEED_MIN and AIRSPEED_MAX).

    The floor is ``min_airspeed`` at ``floor_altitude`` (m AMSL) and keeps its dynamic pressure
    elsewhere: ``min_airspeed sqrt(rho(floor_altitude) / rho(h))`` at altitude h (ISA), an
    equivalent-airspeed floor as ArduPilot's airspeed parameters are, since what runs out is the
    elevator's moment, which goes with the dynamic pressure (21.1 m/s at 150 m, 23.1 at 2000 m,
    24.3 at 3000 m). The default, 22 m/s at 1000 m, is the slowest airspeed of the shipped
    model's climb-performance record (``sim_bridge.trim``): below about 21 m/s the Aerosonde's
    elevator cannot hold steady level flight there (at 20 m/s the trim needs more than full up
    elevator), so a slower command would sink the aircraft. The ceiling is a true airspeed."""
    min_airspeed: float = 22.0
    max_airspeed: float = 30.0
    floor_altitude: float = 1000.0

    def floor(self, altitude: float) -> float:
        """The slowest airspeed (m/s, true) at ``altitude`` (m AMSL)."""
        return self.min_airspeed * math.sqrt(isa_density(self.floor_altitude) /
                                             isa_density(altitude))

    def clip(self, airspeed: float, altitude: float) -> float:
        """``airspeed`` (m/s) limited to the envelope at ``altitude`` (m AMSL)."""
        return max(self.floor(altitude), min(self.max_airspeed, airspeed))


@dataclass(frozen=True)
class PlannerConfig:
    """Planner tunables: bank limit for planning (rad; keep it below the guidance's so that it has
    bank left to correct errors), loiter radius (m) where an item gives none, and for RTL/holds;
    the airspeed envelope guidance flies the legs' speeds in (turns are planned at those)."""
    bank_limit: float = math.radians(25.0)
    loiter_radius: float = 150.0
    g: float = G
    speed: SpeedConfig = SpeedConfig()
    #: a speed hold that replaces the legs' own (a GCS's DO_CHANGE_SPEED), as guidance flies it
    speed_override: SpeedSetting | None = None


@dataclass(frozen=True)
class Leg:
    """The part [s_start, s_end) of the path that flies ``mission.items[item_index]``.

    ``kind``: "waypoint", "loiter", "rtl" or "hold" (the endless circle after the mission, whose
    item_index is the last item's). ``target`` (north, east) m: the waypoint, loiter centre or home.
    ``remaining``: the flight sequence from this leg on (what a replan from here must fly, with
    DO_JUMP counts as they stand); empty for the hold. ``jumps_left``: the DO_JUMP counters
    (item index, repeats left) as they stand on this leg (what a restart resumes with).
    """
    item_index: int
    kind: str
    s_start: float
    s_end: float
    altitude: float
    speed: SpeedSetting
    radius: float
    target: tuple[float, float]
    remaining: tuple[tuple[int, SpeedSetting], ...] = ()
    jumps_left: tuple[tuple[int, int], ...] = ()


@dataclass
class MissionPlan:
    """The planned path, its legs in flight order, and what it was planned for."""
    path: Path
    legs: list[Leg]
    frame: LocalFrame
    wind: tuple[float, float]

    def leg_at(self, s: float) -> Leg:
        """The leg being flown at along-track distance ``s`` (m)."""
        for leg in self.legs:
            if s < leg.s_end:
                return leg
        return self.legs[-1]


def flight_sequence(mission: Mission, start_index: int = 0, cruise: SpeedSetting | None = None,
                    max_steps: int = 256, jumps_left: dict[int, int] | None = None,
                    counters: list[dict[int, int]] | None = None
                    ) -> list[tuple[int, SpeedSetting | None]]:
    """Navigation items in flight order from ``start_index``, each with the speed then in force.

    DO_JUMP sends the sequence back ``param2`` times (-1: forever, cut at ``max_steps`` items);
    DO_CHANGE_SPEED with speed -1 keeps the speed. Stops after RTL or LOITER_UNLIM.
    ``jumps_left`` (item index -> repeats left) starts the DO_JUMP counters where a flight left
    them (a restart, ``companion.store``); missing ones start at their ``param2``. ``counters``,
    when given, receives the counters as they stand at each item of the result.
    """
    items = mission.items
    jumps_left = {i: int(it.param2) for i, it in enumerate(items) if it.command == DO_JUMP} | {
        i: int(n) for i, n in (jumps_left or {}).items()
        if 0 <= i < len(items) and items[i].command == DO_JUMP}
    speed, out, i = cruise, [], start_index
    while 0 <= i < len(items) and len(out) < max_steps:
        it = items[i]
        if it.command == DO_JUMP:
            if jumps_left[i] != 0:
                jumps_left[i] -= 1
                i = int(it.param1)
                continue
        elif it.command == DO_CHANGE_SPEED:
            if it.param2 > 0:
                speed = SpeedSetting(GROUNDSPEED if it.param1 == 1 else AIRSPEED, it.param2)
        else:
            out.append((i, speed))
            if counters is not None:
                counters.append(dict(jumps_left))
            if it.command in (NAV_RETURN_TO_LAUNCH, NAV_LOITER_UNLIM):
                break
        i += 1
    return out


def planned_speed(speed: SpeedSetting, config: PlannerConfig, altitude: float) -> float:
    """The speed (m/s) a leg commanded ``speed`` is planned at, at ``altitude`` (m AMSL): the
    one guidance will fly, an airspeed within ``config.speed``'s envelope there; a groundspeed
    of at least the envelope's floor (where the floor binds, downwind, the aircraft flies faster
    over ground than commanded)."""
    envelope, speed = config.speed, config.speed_override or speed
    if speed.kind == AIRSPEED:
        return envelope.clip(speed.speed, altitude)
    return max(speed.speed, envelope.floor(altitude))


def leg_radius(speed: SpeedSetting, wind_speed: float, config: PlannerConfig,
               altitude: float) -> float:
    """Minimum turn radius (m) of a leg flown at ``speed`` (:func:`planned_speed` at
    ``altitude``, m AMSL) in wind of ``wind_speed`` m/s."""
    return min_turn_radius(planned_speed(speed, config, altitude), wind_speed,
                           config.bank_limit, config.g)


def _direction(a: tuple[float, float], b: tuple[float, float]) -> float | None:
    d = math.hypot(b[0] - a[0], b[1] - a[1])
    return None if d < 1e-6 else math.atan2(b[1] - a[1], b[0] - a[0])


def _bisector(prev: tuple[float, float], here: tuple[float, float],
              nxt: tuple[float, float] | None, fallback: float) -> float:
    """Bisector of the legs into and out of ``here``; the incoming leg if none goes out or the
    track reverses; ``fallback`` when no leg is defined."""
    h_in = _direction(prev, here)
    h_out = _direction(here, nxt) if nxt is not None else None
    if h_in is None or h_out is None:
        return fallback if h_in is None and h_out is None else (h_in if h_out is None else h_out)
    if abs(abs(wrap_pi(h_out - h_in)) - math.pi) < 1e-6:
        return h_in
    return wrap_pi(h_in + wrap_pi(h_out - h_in) / 2)


#: evenly spaced headings tried at each waypoint, besides the bisector and the legs' directions
HEADING_SAMPLES = 12


def _candidate_headings(prev, here, nxt, fallback: float) -> list[float]:
    named = [_bisector(prev, here, nxt, fallback), _direction(prev, here),
             _direction(here, nxt) if nxt is not None else None]
    grid = [wrap_pi(2 * math.pi * k / HEADING_SAMPLES) for k in range(HEADING_SAMPLES)]
    return [h for h in named if h is not None] + grid


def choose_headings(start: Pose, points: list[tuple[float, float]], radius: list[float],
                    following: tuple[float, float] | None = None) -> list[float]:
    """Headings at ``points`` (flown in order from ``start``) that make the chain of Dubins paths
    shortest, by dynamic programming over a few candidates per point (the bisector of the legs
    in and out, the two legs' directions, and HEADING_SAMPLES evenly spaced ones). ``radius[j]``
    is the turn radius of the path into ``points[j]``; ``following`` is the target after the last
    point (it only shapes the last point's candidates). The bisector alone can force loops when
    the turn radius is large against the legs (strong wind)."""
    cands, prev = [], start.ne
    for j, here in enumerate(points):
        nxt = points[j + 1] if j + 1 < len(points) else following
        cands.append(_candidate_headings(prev, here, nxt, start.heading))
        prev = here
    cost = [dubins_length(start, Pose(*points[0], h), radius[0]) for h in cands[0]]
    back: list[list[int]] = []
    for j in range(1, len(points)):
        poses_prev = [Pose(*points[j - 1], h) for h in cands[j - 1]]
        new_cost, arg = [], []
        for h in cands[j]:
            end = Pose(*points[j], h)
            totals = [c + dubins_length(p, end, radius[j])
                      for c, p in zip(cost, poses_prev)]
            best = min(range(len(totals)), key=totals.__getitem__)
            new_cost.append(totals[best])
            arg.append(best)
        cost, back = new_cost, back + [arg]
    k = min(range(len(cost)), key=cost.__getitem__)
    chosen = [k]
    for arg in reversed(back):
        k = arg[k]
        chosen.append(k)
    return [cands[j][k] for j, k in enumerate(reversed(chosen))]


_LOITERS = (NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_LOITER_UNLIM)


def _run_headings(mission: Mission, seq, targets, altitudes, k0: int, pose: Pose,
                  wind_speed: float, config: PlannerConfig) -> dict[int, float]:
    """Headings for the run of waypoint/RTL steps from step ``k0`` up to the next loiter
    (``altitudes``: each step's planning altitude, m AMSL)."""
    k1 = k0
    while k1 < len(seq) and mission.items[seq[k1][0]].command not in _LOITERS:
        k1 += 1
    radii = [leg_radius(seq[k][1], wind_speed, config, altitudes[k]) for k in range(k0, k1)]
    following = targets[k1] if k1 < len(targets) else None
    chosen = choose_headings(pose, targets[k0:k1], radii, following)
    return dict(zip(range(k0, k1), chosen))


def _loiter_segments(pose: Pose, item: MissionItem, center, radius: float, turn_radius: float,
                     speed: float) -> tuple[list, Pose]:
    direction = -1 if item.param3 < 0 else +1
    entry = circle_entry(pose, center, radius, direction, turn_radius)
    if entry is None:  # too near the circle for a tangent: fly to its nearest point instead
        a = math.atan2(pose.east - center[1], pose.north - center[0])
        target = Pose(center[0] + radius * math.cos(a), center[1] + radius * math.sin(a),
                      wrap_pi(a + direction * math.pi / 2))
        entry = dubins_shortest(pose, target, turn_radius).segments
    segs = list(entry)
    here = segs[-1].point(segs[-1].length) if segs else pose.ne
    start_angle = math.atan2(here[1] - center[1], here[0] - center[0])
    if item.command == NAV_LOITER_TURNS:
        sweep = 2 * math.pi * item.param1
    elif item.command == NAV_LOITER_TIME:
        sweep = item.param1 * speed / radius
    else:
        sweep = math.inf
    loiter = Arc(center, radius, direction, start_angle, sweep)
    segs.append(loiter)
    end = loiter.point(loiter.length) if math.isfinite(sweep) else here
    return segs, Pose(end[0], end[1], loiter.heading_at(loiter.length if math.isfinite(sweep) else 0))


def _hold(pose: Pose, radius: float) -> Arc:
    """An endless clockwise circle that passes through ``pose`` along its heading."""
    r = (-math.sin(pose.heading), math.cos(pose.heading))
    center = (pose.north + radius * r[0], pose.east + radius * r[1])
    return Arc(center, radius, +1, pose.heading - math.pi / 2, math.inf)


def _target(mission: Mission, frame: LocalFrame, item: MissionItem) -> tuple[float, float]:
    if item.command == NAV_RETURN_TO_LAUNCH:
        return 0.0, 0.0
    return frame.to_ne(item.x, item.y)


def _step_altitudes(mission: Mission, seq, start_altitude: float | None) -> list[float]:
    """The target altitude (m AMSL) of each step of ``seq``: its item's; an RTL keeps the one
    before it (``start_altitude`` when it comes first; home's when that is None too)."""
    out, altitude = [], start_altitude
    for i, _ in seq:
        item = mission.items[i]
        if item.command != NAV_RETURN_TO_LAUNCH:
            altitude = mission.altitude_amsl(item)
        elif altitude is None:
            altitude = mission.home_alt
        out.append(altitude)
    return out


def plan_mission(mission: Mission, start: Pose, airspeed: float,
                 wind: tuple[float, float] = (0.0, 0.0), config: PlannerConfig = PlannerConfig(),
                 start_index: int = 0, start_altitude: float | None = None,
                 sequence: list[tuple[int, SpeedSetting]] | None = None,
                 jumps_left: dict[int, int] | None = None,
                 sequence_jumps: list[dict[int, int]] | None = None,
                 altitude_now: float | None = None) -> MissionPlan:
    """Plan ``mission`` from the aircraft's ``start`` pose (local north/east m, course rad).

    ``airspeed`` (m/s) is the cruise speed until a DO_CHANGE_SPEED; ``wind`` (north, east) m/s the
    current estimate; ``start_index`` the first item still to fly; ``start_altitude`` (AMSL m) the
    altitude an RTL keeps when no positioned item comes before it (default: home's);
    ``sequence`` (instead of ``start_index``) the flight sequence to fly, as ``Leg.remaining``,
    with ``sequence_jumps`` its DO_JUMP counters per entry; ``jumps_left`` the counters to start
    with at ``start_index`` (``flight_sequence``); ``altitude_now`` (AMSL m) the altitude the
    first step starts from (default ``start_altitude``), which its turns are planned at if higher
    than its target's.
    """
    frame = LocalFrame(mission.home_lat, mission.home_lon, mission.home_alt)
    wind_speed = math.hypot(*wind)
    jumps = list(sequence_jumps or []) if sequence is not None else []
    seq = list(sequence) if sequence is not None else \
        flight_sequence(mission, start_index, SpeedSetting(AIRSPEED, airspeed),
                        jumps_left=jumps_left, counters=jumps)
    targets = [_target(mission, frame, mission.items[i]) for i, _ in seq]
    altitudes = _step_altitudes(mission, seq, start_altitude)
    # each step's turns are planned at the higher of its start and target altitudes: the floor
    # rises with altitude, and guidance's altitude reference reaches the target only late
    now = altitude_now if altitude_now is not None else start_altitude
    starts = [now if now is not None else a for a in altitudes[:1]]
    planning = [max(a, b) for a, b in zip(starts + altitudes[:-1], altitudes)]
    path, legs, pose = Path(), [], start
    headings: dict[int, float] = {}
    altitude = start_altitude
    for k, (i, speed) in enumerate(seq):
        item = mission.items[i]
        altitude = altitudes[k]
        r_turn = leg_radius(speed, wind_speed, config, planning[k])
        s0 = path.length
        if item.command in _LOITERS:
            given = abs(item.param3) if math.isfinite(item.param3) and item.param3 != 0 \
                else config.loiter_radius
            radius = max(given, r_turn)
            segs, pose = _loiter_segments(pose, item, targets[k], radius, r_turn,
                                          planned_speed(speed, config, planning[k]))
            kind = "loiter"
        else:
            if k not in headings:
                headings.update(_run_headings(mission, seq, targets, planning, k, pose,
                                              wind_speed, config))
            end = Pose(targets[k][0], targets[k][1], headings[k])
            segs = list(dubins_shortest(pose, end, r_turn).segments)
            pose, radius = end, r_turn
            kind = "rtl" if item.command == NAV_RETURN_TO_LAUNCH else "waypoint"
        path.extend(segs)
        counters = tuple(sorted(jumps[k].items())) if k < len(jumps) else ()
        legs.append(Leg(i, kind, s0, path.length, altitude, speed, radius, targets[k],
                        tuple(seq[k:]), counters))
        if not math.isfinite(path.length):
            break
    if math.isfinite(path.length):
        last = legs[-1] if legs else None
        speed = last.speed if last else SpeedSetting(AIRSPEED, airspeed)
        altitude = altitude if altitude is not None else mission.home_alt
        radius = max(config.loiter_radius, leg_radius(speed, wind_speed, config, altitude))
        s0 = path.length
        path.extend([_hold(pose, radius)])
        legs.append(Leg(last.item_index if last else -1, "hold", s0, math.inf, altitude, speed,
                        radius, pose.ne))
    return MissionPlan(path, legs, frame, tuple(wind))


def replan(plan: MissionPlan, mission: Mission, pose: Pose, s: float, wind: tuple[float, float],
           config: PlannerConfig = PlannerConfig(),
           altitude_now: float | None = None) -> MissionPlan:
    """Plan again from the aircraft's ``pose``, flying what was left of ``plan`` at progress ``s``
    (the current leg's item again, DO_JUMP counts as they stood) in the new ``wind``. A loiter
    being flown starts again from its entry; from the hold, the hold is planned again.
    ``altitude_now`` (m AMSL, default the leg's target): where the first leg starts from."""
    leg = plan.leg_at(s)
    cruise = plan.legs[0].speed.speed
    if leg.kind == "hold":
        radius = max(config.loiter_radius,
                     leg_radius(leg.speed, math.hypot(*wind), config, leg.altitude))
        hold = Path([_hold(pose, radius)])
        return MissionPlan(hold, [replace(leg, s_start=0.0, radius=radius, target=pose.ne)],
                           plan.frame, tuple(wind))
    flown = plan.legs[next(k for k, lg in enumerate(plan.legs) if lg is leg):]
    return plan_mission(mission, pose, cruise, wind, config, start_altitude=leg.altitude,
                        altitude_now=altitude_now, sequence=list(leg.remaining),
                        sequence_jumps=[dict(lg.jumps_left) for lg in flown if lg.kind != "hold"])
