"""Dubins geometry, the wind-aware turn radius, path queries and the mission planner."""
import math
from pathlib import Path as FsPath

import numpy as np
import pytest
from scipy.optimize import least_squares

from companion.flight.dubins import (G, WORDS, Arc, Line, Path, Pose, dubins_candidates,
                                     dubins_length, dubins_shortest, dubins_word, min_turn_radius,
                                     replan_needed, wrap_pi)
from companion.flight.mission_files import load_mission
from companion.flight.planner import (AIRSPEED, GROUNDSPEED, PlannerConfig, SpeedConfig,
                                      SpeedSetting, flight_sequence, leg_radius, plan_mission,
                                      replan)
from companion.mission import NAV_LOITER_TURNS, NAV_WAYPOINT

MISSIONS = FsPath(__file__).resolve().parents[1] / "missions"

SEED = 61  # every random draw below comes from np.random.default_rng(SEED)


def test_turn_radius_formula_and_numbers():
    assert min_turn_radius(23.0, 0.0, math.radians(25)) == pytest.approx(23 ** 2 / (G * math.tan(math.radians(25))))
    assert min_turn_radius(23.0, 0.0, math.radians(25)) == pytest.approx(115.68, abs=0.01)
    assert min_turn_radius(23.0, 10.0, math.radians(25)) == pytest.approx(33 ** 2 / (G * math.tan(math.radians(25))))
    assert min_turn_radius(23.0, -10.0, math.radians(25)) == min_turn_radius(23.0, 10.0, math.radians(25))
    with pytest.raises(ValueError):
        min_turn_radius(23.0, 0.0, math.radians(90))


@pytest.mark.parametrize("wind", [0.0, 6.0, 10.0, 15.0])
def test_planned_radius_is_flyable_in_any_wind_direction(wind):
    """Around a whole ground circle of radius R_min, in wind from 36 directions, the bank a
    coordinated turn needs, atan(Vg^2 / (g R cos(chi - psi))), never exceeds the bank limit, and
    reaches it flying downwind (the bound is tight)."""
    va, phi_max = 23.0, math.radians(25)
    r = min_turn_radius(va, wind, phi_max)
    worst = 0.0
    for wdir in np.linspace(0, 2 * math.pi, 36, endpoint=False):
        for chi in np.linspace(0, 2 * math.pi, 360, endpoint=False):
            w_perp = wind * math.sin(wdir - chi)
            w_par = wind * math.cos(wdir - chi)
            wca = -math.asin(w_perp / va)
            vg = va * math.cos(wca) + w_par
            worst = max(worst, math.atan(vg ** 2 / (G * r * math.cos(wca))))
    assert worst <= phi_max + 1e-9
    assert worst > phi_max - 1e-3


def test_straight_line():
    p = dubins_shortest(Pose(0, 0, 0.3), Pose(500 * math.cos(0.3), 500 * math.sin(0.3), 0.3), 100.0)
    assert p.length == pytest.approx(500.0, abs=1e-9)
    assert len(p.segments) == 1 and isinstance(p.segments[0], Line)


@pytest.mark.parametrize("side", [+1, -1])
def test_u_turn_is_a_half_circle(side):
    r = 120.0
    p = dubins_shortest(Pose(0, 0, 0), Pose(0, side * 2 * r, math.pi), r)
    assert p.length == pytest.approx(math.pi * r, abs=1e-6)
    assert len(p.segments) == 1 and p.segments[0].direction == side


def _forward(pose: Pose, word: str, params, r: float) -> Pose:
    """Independent kinematic model: fly the word's pieces one after another."""
    n, e, h = pose.north, pose.east, pose.heading
    for letter, v in zip(word, params):
        if letter == "S":
            n, e = n + v * math.cos(h), e + v * math.sin(h)
        else:
            s = 1 if letter == "R" else -1
            cn, ce = n - s * r * math.sin(h), e + s * r * math.cos(h)
            h = h + s * v
            n, e = cn + s * r * math.sin(h), ce - s * r * math.cos(h)
    return Pose(n, e, h)


def _brute_force_length(start: Pose, end: Pose, r: float, word: str) -> float | None:
    """Shortest length of ``word`` found by solving its end-pose equations from many starts."""
    is_line = [c == "S" for c in word]
    grid = [math.pi / 3, math.pi, 5 * math.pi / 3]
    span = math.hypot(end.north - start.north, end.east - start.east) + 4 * r
    mids = [0.0, span / 2] if is_line[1] else grid

    def resid(x):
        q = _forward(start, word, x, r)
        return [(q.north - end.north) / r, (q.east - end.east) / r, wrap_pi(q.heading - end.heading)]
    best = None
    lo = [0.0, 0.0, 0.0]
    hi = [2 * math.pi, span if is_line[1] else 2 * math.pi, 2 * math.pi]
    for a in grid:
        for m in mids:
            for b in grid:
                sol = least_squares(resid, [a, m, b], bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
                if max(abs(v) for v in resid(sol.x)) < 1e-7:
                    x = sol.x
                    length = (x[0] + x[2]) * r + (x[1] if is_line[1] else x[1] * r)
                    best = length if best is None else min(best, length)
    return best


def test_six_words_match_brute_force_solutions():
    rng = np.random.default_rng(SEED)
    r = 100.0
    cases = [(Pose(0, 0, 0), Pose(150, 60, math.pi))]  # close: CCC words feasible
    for _ in range(2):
        n, e = rng.uniform(-500, 500, 2)
        cases.append((Pose(0, 0, rng.uniform(-math.pi, math.pi)), Pose(n, e, rng.uniform(-math.pi, math.pi))))
    seen_ccc = False
    for start, end in cases:
        for word in WORDS:
            mine = dubins_word(start, end, r, word)
            brute = _brute_force_length(start, end, r, word)
            if mine is None:
                assert brute is None, (word, start, end)
                continue
            seen_ccc |= word[1] != "S"
            assert brute is not None, (word, start, end)
            assert mine.length == pytest.approx(brute, abs=1e-5 * r), (word, start, end)
            q = _forward(start, word, [x / r if c != "S" else x for c, x in zip(word, mine.lengths)], r)
            assert math.hypot(q.north - end.north, q.east - end.east) < 1e-6
        shortest = dubins_shortest(start, end, r)
        assert shortest.length == pytest.approx(min(p.length for p in dubins_candidates(start, end, r)))
    assert seen_ccc


def _check_continuous(path: Path, s_end: float, min_radius: float, ds: float = 0.5):
    """Position moves at most ds per ds of s and the heading turns at most ds / R_min."""
    s = np.arange(0.0, s_end, ds)
    pts = np.array([path.point(x) for x in s])
    hd = np.array([path.heading(x) for x in s])
    steps = np.hypot(*np.diff(pts, axis=0).T)
    assert steps.max() <= ds * (1 + 1e-9) and steps.min() >= ds * (1 - 0.01)
    turn = np.abs(np.angle(np.exp(1j * np.diff(hd))))
    assert turn.max() <= ds / min_radius * (1 + 1e-6)
    for seg_a, seg_b in zip(path.segments, path.segments[1:]):
        pa, pb = seg_a.point(seg_a.length), seg_b.point(0.0)
        assert math.hypot(pa[0] - pb[0], pa[1] - pb[1]) < 1e-6
        assert abs(wrap_pi(seg_a.heading_at(seg_a.length) - seg_b.heading_at(0.0))) < 1e-9


def test_random_dubins_paths_are_continuous_and_end_at_the_target():
    rng = np.random.default_rng(SEED + 1)
    for _ in range(20):
        r = rng.uniform(50, 300)
        start = Pose(*rng.uniform(-800, 800, 2), rng.uniform(-math.pi, math.pi))
        end = Pose(*rng.uniform(-800, 800, 2), rng.uniform(-math.pi, math.pi))
        dp = dubins_shortest(start, end, r)
        assert dubins_length(start, end, r) == pytest.approx(dp.length, abs=1e-9)
        path = Path(list(dp.segments))
        assert path.length == pytest.approx(dp.length)
        _check_continuous(path, path.length, r)
        q = path.pose(path.length)
        assert math.hypot(q.north - end.north, q.east - end.east) < 1e-6
        assert abs(wrap_pi(q.heading - end.heading)) < 1e-9


def test_path_queries_on_a_line_and_an_arc():
    r = 100.0
    line = Line((0.0, 0.0), 0.0, 200.0)  # northbound
    arc = Arc((200.0, r), r, +1, -math.pi / 2, math.pi / 2)  # right turn to eastbound
    path = Path([line, arc])
    assert path.length == pytest.approx(200 + math.pi * r / 2)
    s = path.closest((50.0, 7.0))
    assert s == pytest.approx(50.0)
    assert path.cross_track((50.0, 7.0), s) == pytest.approx(7.0)  # east of northbound: right, +
    assert path.cross_track((50.0, -3.0), s) == pytest.approx(-3.0)
    p = (200 + 90 * math.cos(math.radians(45)), r - 90 * math.cos(math.radians(45)))  # inside arc
    s = path.closest(p)
    assert s == pytest.approx(200 + r * math.pi / 4, abs=1e-6)
    assert path.cross_track(p, s) == pytest.approx(10.0)  # inside a right turn is right of path
    assert path.curvature(100.0) == 0.0 and path.curvature(250.0) == pytest.approx(1 / r)
    assert path.heading(200 + r * math.pi / 4) == pytest.approx(math.pi / 4)
    ahead = path.lookahead(150.0, 50.0 + r * math.pi / 2)
    assert ahead == pytest.approx((200 + r, r))
    assert path.point(path.length + 30) == pytest.approx((200 + r, r + 30))  # straight on past the end


def test_closest_with_a_hint_follows_a_multi_turn_loiter():
    r = 100.0
    loiter = Arc((0.0, 0.0), r, +1, 0.0, 3 * 2 * math.pi)
    path = Path([loiter])
    p = (r + 2.0, 1e-3)
    assert path.closest(p) == pytest.approx(r * 1e-5, abs=1e-3)  # first turn without a hint
    second = 2 * math.pi * r
    assert path.closest(p, s_hint=second - 5.0) == pytest.approx(second + r * 1e-5, abs=1e-3)


def test_replan_threshold():
    assert replan_needed(None, (0.0, 0.0))
    assert not replan_needed((6.0, 0.0), (0.0, 6.0))  # direction alone: same radius
    assert not replan_needed((6.0, 0.0), (6.5, 0.0))
    assert replan_needed((6.0, 0.0), (7.5, 0.0))
    assert replan_needed((6.0, 0.0), (6.5, 0.0), stronger=0.2)
    assert replan_needed((6.0, 0.0), (5.5, 0.0), stronger=0.2)       # weaker defaults to it


def test_replans_for_a_stronger_wind_or_a_much_weaker_one_only():
    """The Navigator's thresholds: turbulence moves the wind estimate's speed by +-2 m/s; the
    plan follows a rise of more than 1 m/s (its turns may no longer be flyable) and a fall of
    more than 3 m/s."""
    from companion.navigator import REPLAN_STRONGER_MPS, REPLAN_WEAKER_MPS
    planned = (0.0, 10.0)
    for new, want in (((0.0, 11.2), True), ((0.0, 10.9), False), ((0.0, 7.5), False),
                      ((0.0, 6.5), True), ((10.0, 0.0), False)):    # direction alone: same radius
        assert replan_needed(planned, new, REPLAN_STRONGER_MPS, REPLAN_WEAKER_MPS) is want, new


@pytest.mark.parametrize("wind", [(0.0, 0.0), (0.0, -6.0), (10.0, 0.0), (-7.07, 7.07), (0.0, 15.0)])
@pytest.mark.parametrize("name", ["default.waypoints", "loiter.waypoints", "jump_speed.waypoints"])
def test_mission_plan_reaches_every_item_on_a_flyable_path(name, wind):
    mission = load_mission(MISSIONS / name)
    cfg = PlannerConfig()
    plan = plan_mission(mission, Pose(0, 0, 0), 23.0, wind, cfg)
    r_min = min(min_turn_radius(leg.speed.speed, math.hypot(*wind), cfg.bank_limit) for leg in plan.legs)
    for seg in plan.path.segments:
        if isinstance(seg, Arc):
            assert seg.radius >= r_min - 1e-9
    for leg in plan.legs:
        r_leg = min_turn_radius(leg.speed.speed, math.hypot(*wind), cfg.bank_limit)
        assert leg.radius >= r_leg - 1e-9
        if leg.kind in ("waypoint", "rtl"):
            end = plan.path.point(leg.s_end)
            assert math.hypot(end[0] - leg.target[0], end[1] - leg.target[1]) < 1e-6
        if leg.kind == "loiter":
            mid = plan.path.point(leg.s_end - 1.0)
            d = math.hypot(mid[0] - leg.target[0], mid[1] - leg.target[1])
            assert d == pytest.approx(leg.radius, abs=1e-6) and leg.radius >= 250.0
    assert plan.legs[-1].kind == "hold" and math.isinf(plan.path.length)
    last = plan.legs[-2]
    assert last.kind == "rtl" and last.target == (0.0, 0.0)
    _check_continuous(plan.path, plan.legs[-1].s_start + 100.0, r_min, ds=1.0)


def test_headings_avoid_loops_in_strong_wind():
    """At 10 m/s wind (R_min 238 m on 600-730 m legs) no default leg is longer than its chord
    plus 45 % (the bisector heading alone made one leg 2000 m, a full loop)."""
    mission = load_mission(MISSIONS / "default.waypoints")
    plan = plan_mission(mission, Pose(0, 0, 0), 23.0, (10.0, 0.0))
    prev = (0.0, 0.0)
    for leg in plan.legs[:-1]:
        chord = math.hypot(leg.target[0] - prev[0], leg.target[1] - prev[1])
        assert leg.s_end - leg.s_start < 1.45 * chord, leg
        prev = leg.target


def test_sequence_unrolls_jumps_and_applies_speed_changes():
    mission = load_mission(MISSIONS / "jump_speed.waypoints")
    seq = flight_sequence(mission, cruise=SpeedSetting(AIRSPEED, 23.0))
    assert [i for i, _ in seq] == [1, 2, 3, 1, 2, 3, 6, 7]
    assert seq[0][1] == SpeedSetting(AIRSPEED, 22.0)
    assert seq[-1][1] == SpeedSetting(GROUNDSPEED, 25.0)
    assert [i for i, _ in flight_sequence(mission, start_index=5)] == [6, 7]


def test_loiter_turns_sweep_and_endless_hold():
    mission = load_mission(MISSIONS / "loiter.waypoints")
    plan = plan_mission(mission, Pose(0, 0, 0), 23.0)
    leg = next(lg for lg in plan.legs if mission.items[lg.item_index].command == NAV_LOITER_TURNS)
    loiter = next(sg for sg in plan.path.segments if isinstance(sg, Arc) and sg.radius == 250.0)
    assert loiter.sweep == pytest.approx(2 * 2 * math.pi) and loiter.direction == +1
    assert leg.s_end - leg.s_start >= loiter.length
    hold = plan.path.segments[-1]
    assert math.isinf(hold.sweep)
    # far along the endless circle the path is still on it
    q = plan.path.point(plan.legs[-1].s_start + 10_000.0)
    assert math.hypot(q[0] - hold.center[0], q[1] - hold.center[1]) == pytest.approx(hold.radius)


def test_plan_from_a_mid_mission_start():
    mission = load_mission(MISSIONS / "default.waypoints")
    plan = plan_mission(mission, Pose(700.0, 300.0, 1.0), 23.0, start_index=2)
    assert [lg.item_index for lg in plan.legs][:2] == [2, 3]
    assert mission.items[2].command == NAV_WAYPOINT
    assert plan.path.point(0.0) == pytest.approx((700.0, 300.0))


def test_legs_are_planned_at_the_speed_guidance_flies():
    """A speed below the envelope's floor (AIRSPEED_MIN) is flown at the floor, so its turns are
    planned there: an airspeed leg at the clipped airspeed, a groundspeed leg at no less than the
    floor (downwind the floor makes the aircraft faster over ground than commanded); a speed
    inside the envelope is planned as commanded."""
    config = PlannerConfig(speed=SpeedConfig(22.0, 30.0, floor_altitude=1000.0))
    bank, w = config.bank_limit, 8.0
    for speed, planned in [(SpeedSetting(AIRSPEED, 18.0), 22.0), (SpeedSetting(AIRSPEED, 34.0), 30.0),
                           (SpeedSetting(AIRSPEED, 25.0), 25.0),
                           (SpeedSetting(GROUNDSPEED, 15.0), 22.0),
                           (SpeedSetting(GROUNDSPEED, 27.0), 27.0)]:
        assert leg_radius(speed, w, config, 1000.0) == \
            pytest.approx(min_turn_radius(planned, w, bank), rel=1e-12)
    # at 3000 m the floor is 24.3 m/s (the same dynamic pressure): a 23 m/s leg is planned there
    floor = config.speed.floor(3000.0)
    assert 24.2 < floor < 24.4
    assert leg_radius(SpeedSetting(AIRSPEED, 23.0), w, config, 3000.0) == \
        pytest.approx(min_turn_radius(floor, w, bank), rel=1e-12)


def test_descents_and_timed_loiters_are_planned_at_the_speed_flown():
    """A leg descending from 3000 to 1000 m AMSL is planned at the floor of its start (24.3
    m/s: guidance's altitude reference, and so its floor, comes down only along the leg), and a
    replan on the way down at the floor where the aircraft is; a
    NAV_LOITER_TIME after a DO_CHANGE_SPEED below the floor sweeps time x the floor's speed /
    radius (the speed flown), not the commanded one."""
    from companion.mission import DO_CHANGE_SPEED, NAV_LOITER_TIME, Mission, MissionItem
    config = PlannerConfig()
    floor = config.speed.floor
    items = (MissionItem(0, NAV_WAYPOINT, x=52.10, y=-0.6161, z=3000.0),
             MissionItem(1, NAV_WAYPOINT, x=52.12, y=-0.6161, z=1000.0),
             MissionItem(2, DO_CHANGE_SPEED, param1=0.0, param2=15.0, param3=-1.0),
             MissionItem(3, NAV_LOITER_TIME, param1=60.0, param3=200.0, x=52.14, y=-0.6161,
                         z=1000.0))
    plan = plan_mission(Mission(52.0722, -0.6161, 0.0, items), Pose(0.0, 0.0, 0.0), 23.0,
                        config=config, start_altitude=3000.0)
    descent, loiter = plan.legs[1], plan.legs[2]
    assert descent.radius == pytest.approx(min_turn_radius(floor(3000.0), 0.0, config.bank_limit))
    arc = plan.path.segments[-2]                       # the loiter circle, before the hold
    assert loiter.kind == "loiter" and arc.radius == 200.0
    assert arc.sweep == pytest.approx(60.0 * floor(1000.0) / 200.0, rel=1e-12)
    # a replan half way down starts the leg from where the aircraft is (2000 m), not its target
    s_mid = 0.5 * (descent.s_start + descent.s_end)
    again = replan(plan, Mission(52.0722, -0.6161, 0.0, items), plan.path.pose(s_mid), s_mid,
                   (0.0, 0.0), config, altitude_now=2000.0)
    assert again.legs[0].radius == pytest.approx(min_turn_radius(floor(2000.0), 0.0,
                                                                 config.bank_limit))


def test_replan_keeps_the_jump_counts_and_the_current_item():
    """A replan in the second lap of the DO_JUMP loop flies the rest once, not the loop again."""
    mission = load_mission(MISSIONS / "jump_speed.waypoints")
    plan = plan_mission(mission, Pose(0, 0, 0), 23.0)
    second_lap = plan.legs[4]  # items 1, 2, 3, 1, [2], 3, 6, 7
    s = (second_lap.s_start + second_lap.s_end) / 2
    pose = plan.path.pose(s)
    new = replan(plan, mission, pose, s, (0.0, 10.0))
    assert [lg.item_index for lg in new.legs] == [2, 3, 6, 7, 7]
    assert new.path.point(0.0) == pytest.approx(pose.ne)
    assert new.legs[0].radius == pytest.approx(min_turn_radius(22.0, 10.0, PlannerConfig().bank_limit))
    assert new.wind == (0.0, 10.0)
    hold_s = plan.legs[-1].s_start + 50.0
    held = replan(plan, mission, plan.path.pose(hold_s), hold_s, (0.0, 10.0))
    assert [lg.kind for lg in held.legs] == ["hold"] and held.legs[0].radius >= 238.0


def _closest_exhaustive(path: Path, p, s_hint: float, behind: float, ahead: float) -> float:
    """Path.closest without its skipping of far arcs: every segment of the window searched."""
    lo, hi = max(s_hint - behind, 0.0), s_hint + ahead
    best, best_d = lo, math.inf
    for seg, start in zip(path.segments, path._starts):
        a, b = max(lo - start, 0.0), min(hi - start, seg.length)
        if start > hi or a > b:
            continue
        t = seg.closest(p, a, b, s_hint - start)
        q = seg.point(t)
        d = math.hypot(q[0] - p[0], q[1] - p[1])
        if d < best_d - 1e-9:
            best, best_d = start + t, d
    return best


def test_closest_skips_only_arcs_that_cannot_win():
    """The progress search skips an arc whose circle is farther than the best point so far; the
    answer must be bitwise the exhaustive search's, on the planned missions, from points near
    and far from the path (including exactly on it and on arc centres)."""
    rng = np.random.default_rng(SEED)
    checked = 0
    for name in ("default.waypoints", "loiter.waypoints", "jump_speed.waypoints"):
        mission = load_mission(MISSIONS / name)
        for _ in range(4):
            wind = tuple(rng.uniform(-12, 12, 2))
            plan = plan_mission(mission, Pose(*rng.uniform(-300, 300, 2), rng.uniform(-3, 3)),
                                23.0, wind, PlannerConfig())
            path = plan.path
            finite = plan.legs[-1].s_start + 500.0
            for _ in range(150):
                s_hint = rng.uniform(0, finite)
                q = path.point(s_hint + rng.uniform(-20, 200))
                kind = rng.integers(4)
                if kind == 0:
                    p = q                                       # on the path
                elif kind == 1:
                    arcs = [sg for sg in path.segments if isinstance(sg, Arc)]
                    p = arcs[rng.integers(len(arcs))].center   # a centre: all of its arc ties
                else:
                    p = (q[0] + rng.normal(0, 30 * kind), q[1] + rng.normal(0, 30 * kind))
                ahead, behind = rng.choice([300.0, 500.0]), rng.choice([0.0, 50.0])
                got = path.closest(p, s_hint, behind=behind, ahead=ahead)
                assert got == _closest_exhaustive(path, p, s_hint, behind, ahead), (name, p, s_hint)
                checked += 1
    assert checked == 3 * 4 * 150


def test_segment_nearest_gives_the_distance_to_its_point():
    """Arc.nearest / Line.nearest: (closest, the distance to point(closest)), bitwise."""
    rng = np.random.default_rng(SEED + 1)
    segs = [Line((10.0, -5.0), 0.7, 250.0), Arc((0.0, 0.0), 80.0, 1, 0.3, 4.0),
            Arc((5.0, 9.0), 120.0, -1, -2.0, 3 * math.pi)]
    for seg in segs:
        for _ in range(300):
            p = tuple(rng.uniform(-300, 300, 2))
            lo = rng.uniform(0, seg.length / 2)
            hi = rng.uniform(lo, seg.length)
            hint = rng.uniform(lo, hi)
            t, d = seg.nearest(p, lo, hi, hint)
            q = seg.point(t)
            assert t == seg.closest(p, lo, hi, hint) and lo <= t <= hi
            assert d == math.hypot(q[0] - p[0], q[1] - p[1])
