"""Dubins paths (thesis 8.3.3, 11.1) in the local north/east plane, and the path queries guidance needs.

Frame and signs: positions are (north, east) metres (the NED frame's horizontal plane about home,
``companion.flight.geo``); a heading is the course over ground in radians from north, clockwise
(towards east). A right turn (``R``, ``direction=+1``) is clockwise seen from above, so the heading
grows; a left turn (``L``, ``direction=-1``) is anticlockwise. Curvature is signed the same way
(+1/R on a right turn). Cross-track error is positive when the aircraft is right of the path.

A Dubins path between two oriented points is the shortest curve of bounded curvature joining them;
it is one of six words, CSC (LSL, RSR, LSR, RSL) or CCC (RLR, LRL) (Dubins 1957). Each word is
built here from the geometry of its circles (tangent lines between two turn circles, or a third
circle touching both) and the shortest feasible word is chosen.

The turn radius accounts for wind. In steady wind W, a coordinated turn at airspeed Va and bank
phi turns the air velocity at g tan(phi) / Va; following a ground circle of radius R at ground speed
Vg then takes tan(phi) = Vg^2 / (g R cos(chi - psi)) (chi course, psi heading), which is largest
flying downwind, where Vg = Va + |W| and chi = psi. Planning with

    R_min = (Va + |W|)^2 / (g tan(phi_max))

(the still-air radius at the worst-case ground speed) therefore makes every arc flyable at a bank
of at most phi_max whatever the wind's direction (``tests/test_dubins.py`` checks the bound around
a whole circle). Only |W| enters the geometry, so a plan needs redoing only when the wind *speed*
changes (``replan_needed``).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

G = 9.80665  # m/s^2
TWO_PI = 2.0 * math.pi
_EPS = 1e-9


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


def _ccw_mod(a: float) -> float:
    """Angle in [0, 2 pi), with values within 1e-9 of 2 pi folded to 0 (numerical wrap)."""
    a %= TWO_PI
    return 0.0 if a > TWO_PI - _EPS else a


def min_turn_radius(airspeed: float, wind_speed: float, bank_limit: float, g: float = G) -> float:
    """R_min = (Va + |W|)^2 / (g tan(phi_max)) in metres (see module docstring)."""
    if not (airspeed > 0 and 0 < bank_limit < math.pi / 2):
        raise ValueError(f"need airspeed > 0 and 0 < bank_limit < pi/2, got {airspeed}, {bank_limit}")
    return (airspeed + abs(wind_speed)) ** 2 / (g * math.tan(bank_limit))


def replan_needed(old_wind: tuple[float, float] | None, new_wind: tuple[float, float],
                  stronger: float = 1.0, weaker: float | None = None) -> bool:
    """True when the wind speed (m/s, from north/east components) rose by more than
    ``stronger`` or fell by more than ``weaker`` (default: ``stronger``).

    The planned geometry depends on the wind only through R_min, i.e. through |W|; a change of
    direction alone leaves it flyable, and so does a weaker wind (the turns are then only wider
    than needed): hence the two thresholds. Why the Navigator's are asymmetric (1 m/s stronger,
    3 m/s weaker, ``companion.navigator``): in turbulence the estimate's speed wanders by +-2
    m/s; a symmetric 1 m/s threshold replanned every 5-10 s in ``missions/windy.toml``, each
    replan restarting the path from the aircraft, and a replan near a waypoint can add a loop
    (one leg took 330 s). The planned wind then ratchets up to the gusty estimate's peaks and
    stays there. ``old_wind`` None (nothing planned yet) needs a plan.
    """
    if old_wind is None:
        return True
    change = math.hypot(*new_wind) - math.hypot(*old_wind)
    return change > stronger or change < -(stronger if weaker is None else weaker)


def cross_track_of(p: tuple[float, float], north: float, east: float, heading: float) -> float:
    """Signed distance (m, + right) of ``p`` from the line through (north, east) along
    ``heading`` (rad): the cross-track error about that path point."""
    r = _right(heading)
    return (p[0] - north) * r[0] + (p[1] - east) * r[1]


def _unit(h: float) -> tuple[float, float]:
    return math.cos(h), math.sin(h)


def _right(h: float) -> tuple[float, float]:
    """Unit normal pointing right of heading ``h``."""
    return -math.sin(h), math.cos(h)


@dataclass(frozen=True)
class Pose:
    """Position (north, east) m and heading (rad from north, clockwise)."""
    north: float
    east: float
    heading: float

    @property
    def ne(self) -> tuple[float, float]:
        return self.north, self.east


@dataclass(frozen=True)
class Line:
    """A straight segment from ``start`` along ``heading`` for ``length`` metres."""
    start: tuple[float, float]
    heading: float
    length: float
    _u: tuple[float, float] = field(init=False, repr=False, compare=False)  # _unit(heading)

    def __post_init__(self):
        object.__setattr__(self, "_u", _unit(self.heading))

    def point(self, t: float) -> tuple[float, float]:
        u = self._u
        return self.start[0] + t * u[0], self.start[1] + t * u[1]

    def heading_at(self, t: float) -> float:
        return self.heading

    def curvature(self, t: float) -> float:
        return 0.0

    def closest(self, p: tuple[float, float], lo: float, hi: float, hint: float | None) -> float:
        """Distance along the line of the point nearest ``p`` within [lo, hi]."""
        return self.nearest(p, lo, hi, hint)[0]

    def nearest(self, p: tuple[float, float], lo: float, hi: float,
                hint: float | None) -> tuple[float, float]:
        """(:meth:`closest`, the distance from ``p`` to that point, m)."""
        u, (n0, e0) = self._u, self.start
        t = min(max((p[0] - n0) * u[0] + (p[1] - e0) * u[1], lo), hi)
        return t, math.hypot(n0 + t * u[0] - p[0], e0 + t * u[1] - p[1])


@dataclass(frozen=True)
class Arc:
    """An arc of ``radius`` about ``center``, turning ``direction`` (+1 right, -1 left).

    ``start_angle`` is the polar angle of the start point about the centre (point = centre +
    R (cos a, sin a) in (north, east)); ``sweep`` >= 0 the angle turned (``math.inf``: a loiter
    that never ends). Heading on the arc = polar angle + direction * pi/2.
    """
    center: tuple[float, float]
    radius: float
    direction: int
    start_angle: float
    sweep: float
    length: float = field(init=False, repr=False, compare=False)   # radius * sweep, m

    def __post_init__(self):
        object.__setattr__(self, "length", self.radius * self.sweep)

    def _angle(self, t: float) -> float:
        return self.start_angle + self.direction * t / self.radius

    def point(self, t: float) -> tuple[float, float]:
        a = self._angle(t)
        return self.center[0] + self.radius * math.cos(a), self.center[1] + self.radius * math.sin(a)

    def heading_at(self, t: float) -> float:
        return wrap_pi(self._angle(t) + self.direction * math.pi / 2)

    def curvature(self, t: float) -> float:
        return self.direction / self.radius

    def closest(self, p: tuple[float, float], lo: float, hi: float, hint: float | None) -> float:
        """Distance along the arc of the point nearest ``p`` within [lo, hi] (finite); on a multi-turn
        arc the candidate nearest ``hint`` (else the first) wins, so progress never skips a turn."""
        return self.nearest(p, lo, hi, hint)[0]

    def nearest(self, p: tuple[float, float], lo: float, hi: float,
                hint: float | None) -> tuple[float, float]:
        """(:meth:`closest`, the distance from ``p`` to that point, m). The candidates are the
        projections of ``p`` on the circle (one per turn) within [lo, hi], and lo and hi; the
        first of the least (distance rounded to 1e-6 m, |t - hint|) wins."""
        (cn, ce), radius, direction, a0 = self.center, self.radius, self.direction, self.start_angle
        pn, pe = p
        phi = math.atan2(pe - ce, pn - cn)
        base = _ccw_mod(direction * (phi - a0)) * radius
        period = TWO_PI * radius
        ref = lo if hint is None else hint
        k = math.floor((ref - base) / period)
        ts = [c for c in (base + (k - 1) * period, base + k * period, base + (k + 1) * period,
                          base + (k + 2) * period) if lo <= c <= hi]
        ts += (lo, hi)
        best = lo
        best_d = best_r = best_off = None
        for t in ts:
            a = a0 + direction * t / radius        # point(t), written out
            d = math.hypot(cn + radius * math.cos(a) - pn, ce + radius * math.sin(a) - pe)
            r, off = round(d, 6), abs(t - ref)
            if best_r is None or r < best_r or (r == best_r and off < best_off):
                best, best_d, best_r, best_off = t, d, r, off
        return best, best_d


Segment = Line | Arc


def _turn_center(pose: Pose, radius: float, direction: int) -> tuple[float, float]:
    """Centre of the turn circle of ``radius`` that ``pose`` flies ``direction`` (+1 right)."""
    return (pose.north - direction * radius * math.sin(pose.heading),
            pose.east + direction * radius * math.cos(pose.heading))


def _arc_from(pose: Pose, radius: float, direction: int, sweep: float) -> Arc:
    return Arc(_turn_center(pose, radius, direction), radius, direction,
               pose.heading - direction * math.pi / 2, sweep)


@dataclass(frozen=True)
class DubinsPath:
    """One Dubins word from ``start`` to ``end``: its segments (zero-length ones dropped)."""
    word: str
    segments: tuple[Segment, ...]
    lengths: tuple[float, float, float]

    @property
    def length(self) -> float:
        return sum(self.lengths)


_TURN = {"L": -1, "R": +1}


def _tangent(c1, s1: int, r1: float, c2, s2: int, r2: float):
    """Heading and length of the line leaving circle 1 (direction s1) onto circle 2 (s2), or None.

    With n the right normal of the line heading psi, the tangent points are p_i = c_i - s_i r_i n,
    so c2 - c1 = L u + (s2 r2 - s1 r1) n: sin(phi - psi) = (s2 r2 - s1 r1) / D.
    """
    vn, ve = c2[0] - c1[0], c2[1] - c1[1]
    d = math.hypot(vn, ve)
    k = s2 * r2 - s1 * r1
    if d < _EPS or abs(k) > d:
        return None
    psi = math.atan2(ve, vn) - math.asin(k / d)
    return psi, math.sqrt(max(d * d - k * k, 0.0))


def _csc_params(start: Pose, end: Pose, radius: float, s1: int, s3: int):
    """(first centre, last centre, line heading, (arc, line, arc) lengths) of a CSC word, or None."""
    c1, c3 = _turn_center(start, radius, s1), _turn_center(end, radius, s3)
    tan = _tangent(c1, s1, radius, c3, s3, radius)
    if tan is None:
        return None
    psi, line_len = tan
    lengths = (_ccw_mod(s1 * (psi - start.heading)) * radius, line_len,
               _ccw_mod(s3 * (end.heading - psi)) * radius)
    return c1, c3, psi, lengths


def _ccc_params(start: Pose, end: Pose, radius: float, s: int):
    """Both solutions of a CCC word turning ``s`` first: (middle centre, the headings where the
    middle arc begins and ends, (arc, arc, arc) lengths); empty when the circles are too far."""
    c1, c2 = _turn_center(start, radius, s), _turn_center(end, radius, s)
    vn, ve = c2[0] - c1[0], c2[1] - c1[1]
    d = math.hypot(vn, ve)
    if d < _EPS or d > 4 * radius:
        return []
    h = math.sqrt(max(4 * radius * radius - d * d / 4, 0.0))
    out = []
    for side in (+1, -1):
        c3 = (c1[0] + vn / 2 - side * h * ve / d, c1[1] + ve / 2 + side * h * vn / d)
        # the arcs meet half-way between the centres
        psi1 = math.atan2(c3[1] - c1[1], c3[0] - c1[0]) + s * math.pi / 2
        psi2 = math.atan2(c2[1] - c3[1], c2[0] - c3[0]) - s * math.pi / 2
        lengths = (_ccw_mod(s * (psi1 - start.heading)) * radius,
                   _ccw_mod(-s * (psi2 - psi1)) * radius, _ccw_mod(s * (end.heading - psi2)) * radius)
        out.append((c1, c3, c2, psi1, psi2, lengths))
    return out


def _csc(start: Pose, end: Pose, radius: float, word: str) -> DubinsPath | None:
    s1, s3 = _TURN[word[0]], _TURN[word[2]]
    params = _csc_params(start, end, radius, s1, s3)
    if params is None:
        return None
    c1, c3, psi, (l1, line_len, l3) = params
    arc1 = Arc(c1, radius, s1, start.heading - s1 * math.pi / 2, l1 / radius)
    segs = (arc1, Line(arc1.point(l1), psi, line_len),
            Arc(c3, radius, s3, psi - s3 * math.pi / 2, l3 / radius))
    return DubinsPath(word, segs, (l1, line_len, l3))


def _ccc(start: Pose, end: Pose, radius: float, word: str) -> list[DubinsPath]:
    s = _TURN[word[0]]
    out = []
    for c1, c3, c2, psi1, psi2, (l1, l2, l3) in _ccc_params(start, end, radius, s):
        arcs = (Arc(c1, radius, s, start.heading - s * math.pi / 2, l1 / radius),
                Arc(c3, radius, -s, psi1 + s * math.pi / 2, l2 / radius),
                Arc(c2, radius, s, psi2 - s * math.pi / 2, l3 / radius))
        out.append(DubinsPath(word, arcs, (l1, l2, l3)))
    return out


def _same_pose(a: Pose, b: Pose) -> bool:
    return math.hypot(b.north - a.north, b.east - a.east) < 1e-6 \
        and abs(wrap_pi(b.heading - a.heading)) < 1e-9


def dubins_length(start: Pose, end: Pose, radius: float) -> float:
    """Length (m) of the shortest Dubins path, without building its segments (for planners that
    compare many candidates)."""
    if _same_pose(start, end):
        return 0.0
    best = math.inf
    for s1, s3 in ((-1, -1), (1, 1), (-1, 1), (1, -1)):
        params = _csc_params(start, end, radius, s1, s3)
        if params is not None:
            best = min(best, sum(params[3]))
    for s in (-1, 1):
        for sol in _ccc_params(start, end, radius, s):
            best = min(best, sum(sol[5]))
    return best


WORDS = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")


def dubins_word(start: Pose, end: Pose, radius: float, word: str) -> DubinsPath | None:
    """The path of one word (the shorter of the two CCC solutions), or None when infeasible."""
    if word[1] == "S":
        return _csc(start, end, radius, word)
    paths = _ccc(start, end, radius, word)
    return min(paths, key=lambda p: p.length) if paths else None


def dubins_candidates(start: Pose, end: Pose, radius: float) -> list[DubinsPath]:
    """Every feasible word's path from ``start`` to ``end`` at turn ``radius`` (m)."""
    paths = [dubins_word(start, end, radius, w) for w in WORDS]
    return [p for p in paths if p is not None]


def dubins_shortest(start: Pose, end: Pose, radius: float) -> DubinsPath:
    """The shortest Dubins path (CSC words with equal turns are always feasible); no segments
    when ``start`` and ``end`` are the same pose."""
    if not radius > 0:
        raise ValueError(f"turn radius must be positive, got {radius}")
    if _same_pose(start, end):
        return DubinsPath("", (), (0.0, 0.0, 0.0))
    best = min(dubins_candidates(start, end, radius), key=lambda p: p.length)
    segs = tuple(sg for sg in best.segments if sg.length > 1e-9)
    return DubinsPath(best.word, segs, best.lengths)


def circle_entry(start: Pose, center: tuple[float, float], radius: float, direction: int,
                 turn_radius: float) -> tuple[Segment, ...] | None:
    """Turn (at ``turn_radius``) and straight line from ``start`` onto a circle flown ``direction``,
    arriving tangentially; the shorter of the two first-turn directions, None when ``start`` is too
    close to (or inside) the circle for a tangent."""
    best = None
    for s1 in (-1, +1):
        a1 = _arc_from(start, turn_radius, s1, 0.0)
        tan = _tangent(a1.center, s1, turn_radius, center, direction, radius)
        if tan is None:
            continue
        psi, line_len = tan
        arc = Arc(a1.center, turn_radius, s1, a1.start_angle, _ccw_mod(s1 * (psi - start.heading)))
        total = arc.length + line_len
        if best is None or total < best[0]:
            best = (total, (arc, Line(arc.point(arc.length), psi, line_len)))
    if best is None:
        return None
    return tuple(sg for sg in best[1] if sg.length > 1e-9)


@dataclass
class Path:
    """Segments laid end to end, with queries by distance along the path ``s`` (m).

    The last segment may be an endless arc (a loiter): ``length`` is then infinite.
    """
    segments: list[Segment] = field(default_factory=list)

    def __post_init__(self):
        self._starts = []
        total = 0.0
        for seg in self.segments:
            self._starts.append(total)
            total += seg.length
        self._length = total

    def extend(self, segs) -> None:
        for seg in segs:
            if not math.isfinite(self._length):
                raise ValueError("cannot extend a path that ends in an endless loiter")
            self.segments.append(seg)
            self._starts.append(self._length)
            self._length += seg.length

    @property
    def length(self) -> float:
        return self._length

    def _locate(self, s: float) -> tuple[Segment, float]:
        if not self.segments:
            raise ValueError("empty path")
        s = max(s, 0.0)
        k = max(bisect.bisect_right(self._starts, s) - 1, 0)
        return self.segments[k], s - self._starts[k]

    def point(self, s: float) -> tuple[float, float]:
        """(north, east) at ``s``; past a finite end the path continues straight on."""
        return self._point_on(*self._locate(s))

    @staticmethod
    def _point_on(seg: Segment, t: float) -> tuple[float, float]:
        """(north, east) ``t`` metres along ``seg``, straight on past its end."""
        if t > seg.length:
            n, e = seg.point(seg.length)
            u = _unit(seg.heading_at(seg.length))
            return n + (t - seg.length) * u[0], e + (t - seg.length) * u[1]
        return seg.point(t)

    def heading(self, s: float) -> float:
        """Tangent heading (rad from north, clockwise) at ``s``."""
        seg, t = self._locate(s)
        return seg.heading_at(min(t, seg.length))

    def curvature(self, s: float) -> float:
        """Signed curvature (1/m, + for a right turn) at ``s``; 0 past a finite end."""
        seg, t = self._locate(s)
        return 0.0 if t > seg.length else seg.curvature(t)

    def pose(self, s: float) -> Pose:
        """Position and tangent heading at ``s`` (:meth:`point`, :meth:`heading`)."""
        return Pose(*self.point_heading(s)[:3])

    def point_heading(self, s: float) -> tuple[float, float, float, float]:
        """(north, east, tangent heading, curvature) at ``s`` (:meth:`point`, :meth:`heading`,
        :meth:`curvature`), the segment located once."""
        seg, t = self._locate(s)
        n, e = self._point_on(seg, t)
        if t > seg.length:
            return n, e, seg.heading_at(seg.length), 0.0
        return n, e, seg.heading_at(t), seg.curvature(t)

    def closest(self, p: tuple[float, float], s_hint: float | None = None,
                behind: float = 50.0, ahead: float = 500.0) -> float:
        """Along-track distance of the path point nearest ``p`` (north, east m).

        With ``s_hint`` (the previous progress) only [s_hint - behind, s_hint + ahead] is searched,
        so a path that crosses itself or loiters does not make progress jump; without it, the whole
        path (the first turn of an endless loiter).
        """
        lo, hi = (0.0, self._length) if s_hint is None else (max(s_hint - behind, 0.0), s_hint + ahead)
        if not math.isfinite(hi):
            hi = lo + 1e6 if s_hint is None else hi
        best, best_d = lo, math.inf
        segments, starts = self.segments, self._starts
        for k in range(max(bisect.bisect_right(starts, lo) - 1, 0), len(segments)):
            seg, start = segments[k], starts[k]
            if start > hi:
                break
            a, b = max(lo - start, 0.0), min(hi - start, seg.length)
            if a > b:
                continue
            if type(seg) is Arc and best_d < math.inf and abs(math.hypot(
                    p[0] - seg.center[0], p[1] - seg.center[1]) - seg.radius) > best_d + 1e-6:
                continue      # its whole circle is farther than the best (rounding margin 1e-6 m)
            t, d = seg.nearest(p, a, b, None if s_hint is None else s_hint - start)
            if d < best_d - 1e-9:
                best, best_d = start + t, d
        return best

    def cross_track(self, p: tuple[float, float], s: float) -> float:
        """Signed cross-track error (m, + right of the path) of ``p`` about the path point at ``s``."""
        return cross_track_of(p, *self.point_heading(s)[:3])

    def lookahead(self, s: float, distance: float) -> tuple[float, float]:
        """The path point ``distance`` metres ahead of ``s``."""
        return self.point(s + distance)
