"""Guidance in a kinematic point-mass simulation (unicycle with a bank lag and bank-rate limit,
steady wind), the wind triangle, the altitude reference and the speed hold.

The simulated aircraft: bank follows the command with a 0.5 s lag and at most 30 deg/s, heading
turns at g tan(bank) / Va, airspeed follows the reference with a 3 s lag, ground velocity is air
velocity plus wind, Euler steps of 0.05 s (guidance at 20 Hz). It has no other dynamics, so the
thresholds below are tighter than the full system's goals (cross-track RMS <= 2 m on straight legs).
"""
import math
from pathlib import Path as FsPath

import numpy as np
import pytest

from companion.flight.dubins import Arc, Path, Pose
from companion.flight.guidance import (AltitudeReference, ClimbEnvelope, GuidanceConfig,
                                       LateralGuidance, LongitudinalConfig, MissionGuidance,
                                       airspeed_for_groundspeed, wind_correction)
from companion.flight.mission_files import load_mission
from companion.flight.planner import GROUNDSPEED, SpeedConfig, plan_mission
from companion.mission import POSITION_COMMANDS

MISSIONS = FsPath(__file__).resolve().parents[1] / "missions"
G = 9.80665
SEED = 11  # the random draws below: np.random.default_rng(SEED)


def _fly(mission, wind, va=23.0, dt=0.05, t_max=900.0, config=GuidanceConfig()):
    """Fly ``mission`` from over home heading north; returns the plan, the log and the events."""
    plan = plan_mission(mission, Pose(0.0, 0.0, 0.0), va, wind)
    guide = MissionGuidance(plan, mission.altitude_amsl(mission.items[0]), config)
    n = e = phi = 0.0
    psi = wind_correction(0.0, va, wind).heading
    log, reached, t = [], [], 0.0
    while t < t_max:
        vn, ve = va * math.cos(psi) + wind[0], va * math.sin(psi) + wind[1]
        out = guide.update(dt, (n, e), (vn, ve), va, wind)
        reached += [(i, n, e) for i in out.reached]
        if out.leg.kind == "hold":
            break
        s = out.lateral.s
        straight = plan.path.curvature(s) == 0 and plan.path.curvature(s - 40.0) == 0
        log.append((t, n, e, out.lateral.cross_track, straight, out.lateral.bank, out.altitude,
                    out.climb_rate, math.hypot(vn, ve), out.leg.speed.kind == GROUNDSPEED, out.leg.speed.speed))
        phi += max(-math.radians(30) * dt, min(math.radians(30) * dt, (out.lateral.bank - phi) / 0.5 * dt))
        psi += G * math.tan(phi) / va * dt
        va += (out.airspeed - va) / 3.0 * dt
        n, e, t = n + vn * dt, e + ve * dt, t + dt
    return plan, np.array(log), reached


WINDS = {"calm": (0.0, 0.0), "10 from N": (-10.0, 0.0), "10 from E": (0.0, -10.0),
         "10 from S": (10.0, 0.0), "10 from W": (0.0, 10.0)}


@pytest.mark.parametrize("wind", list(WINDS), ids=list(WINDS))
def test_default_mission_is_followed_closely(wind):
    mission = load_mission(MISSIONS / "default.waypoints")
    plan, log, reached = _fly(mission, WINDS[wind])
    xt, straight = log[:, 3], log[:, 4].astype(bool)
    rms, rms_straight, worst = np.sqrt(np.mean(xt ** 2)), np.sqrt(np.mean(xt[straight] ** 2)), np.abs(xt).max()
    print(f"{wind}: cross-track RMS {rms:.2f} m (straight {rms_straight:.2f} m), max {worst:.2f} m, "
          f"{log[-1, 0]:.0f} s")
    assert [i for i, *_ in reached] == list(range(len(mission.items)))
    assert rms < 1.5 and rms_straight < 1.0 and worst < 6.0
    assert np.abs(log[:, 5]).max() <= math.radians(30) + 1e-12
    frame = plan.frame
    for i, n, e in reached:  # passing each waypoint (RTL: home) within a few metres
        item = mission.items[i]
        wp = frame.to_ne(item.x, item.y) if item.command in POSITION_COMMANDS else (0.0, 0.0)
        assert math.hypot(n - wp[0], e - wp[1]) < 5.0, (i, n, e, wp)


def test_altitude_references_respect_the_climb_limit_over_the_mission():
    mission = load_mission(MISSIONS / "default.waypoints")
    _, log, _ = _fly(mission, WINDS["10 from W"])
    dt = 0.05
    lim = min(LongitudinalConfig().max_climb_rate, 23.0 * math.sin(math.radians(6)))
    alt, climb = log[:, 6], log[:, 7]
    assert np.abs(climb).max() <= lim + 1e-9
    assert np.abs(np.diff(alt)).max() / dt <= lim + 1e-9
    assert np.abs(np.diff(climb)).max() / dt <= LongitudinalConfig().max_vertical_accel + 1e-9
    targets = sorted({mission.altitude_amsl(i) for i in mission.items if i.command in POSITION_COMMANDS})
    assert alt.max() == pytest.approx(max(targets), abs=1e-6)  # reaches the 1100 m waypoint
    assert alt.min() >= min(targets) - 1e-6 and alt.max() <= max(targets) + 1e-6  # no overshoot


def test_groundspeed_hold_in_wind():
    """25 m/s over ground in 6 m/s of wind needs 19..31 m/s airspeed: the law is tested inside an
    18..32 envelope, so that the clip never binds (the aircraft's 22..30, ``SpeedConfig``, would
    bind on both sides; at 10 m/s the upwind RTL leg would need 35 m/s)."""
    mission = load_mission(MISSIONS / "jump_speed.waypoints")
    wide = GuidanceConfig(speed=SpeedConfig(18.0, 32.0))
    _, log, reached = _fly(mission, (0.0, 6.0), config=wide)
    assert [i for i, *_ in reached] == [1, 2, 3, 1, 2, 3, 6, 7]
    gs_legs = log[:, 9].astype(bool)
    t_start = log[gs_legs, 0][0]
    settled = gs_legs & (log[:, 0] > t_start + 15.0) & log[:, 4].astype(bool)
    err = log[settled, 8] - 25.0
    print(f"groundspeed hold: {settled.sum()} samples, error RMS {np.sqrt(np.mean(err ** 2)):.2f} m/s")
    assert settled.sum() > 100 and np.abs(err).max() < 1.0


def test_wind_correction_angle_matches_the_wind_triangle():
    rng = np.random.default_rng(SEED)
    for _ in range(200):
        chi, va = rng.uniform(-math.pi, math.pi), rng.uniform(15.0, 30.0)
        w = rng.uniform(0.0, 0.9 * va) * np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), math.sin(a)])
        tri = wind_correction(chi, va, tuple(w))
        ground = va * np.array([math.cos(tri.heading), math.sin(tri.heading)]) + w
        along = ground @ [math.cos(chi), math.sin(chi)]
        across = ground @ [-math.sin(chi), math.cos(chi)]
        assert tri.feasible and abs(across) < 1e-9 and along > 0
        assert tri.groundspeed == pytest.approx(along, abs=1e-9)
        assert airspeed_for_groundspeed(tri.groundspeed, chi, tuple(w)) == pytest.approx(va)
    # worked cases: a wind from the west on a northbound course, a headwind, too much crosswind
    tri = wind_correction(0.0, 23.0, (0.0, 5.0))
    assert tri.wca == pytest.approx(-math.asin(5 / 23)) and tri.groundspeed == pytest.approx(math.sqrt(23 ** 2 - 25))
    tri = wind_correction(0.0, 23.0, (-10.0, 0.0))
    assert tri.wca == 0.0 and tri.groundspeed == pytest.approx(13.0)
    assert not wind_correction(0.0, 10.0, (0.0, 12.0)).feasible


def test_pursuit_on_a_circle_commands_the_circle_bank():
    """Exactly on an arc, with the point ahead on it, the L1 law asks for Vg^2 / R."""
    r, v = 150.0, 23.0
    path = Path([Arc((0.0, 0.0), r, +1, math.pi, 4 * math.pi)])  # clockwise, starting at (-r, 0)
    lat = LateralGuidance(path)
    s0 = 0.3 * r
    p = path.point(s0)
    h = path.heading(s0)
    cmd = lat.update(p, (v * math.cos(h), v * math.sin(h)), v, (0.0, 0.0))
    assert cmd.s == pytest.approx(s0, abs=1e-6) and abs(cmd.cross_track) < 1e-9
    assert cmd.bank == pytest.approx(math.atan(v * v / (G * r)), rel=1e-9)
    assert cmd.yaw_rate == pytest.approx(v / r, rel=1e-9)


def test_altitude_reference_profile():
    cfg = LongitudinalConfig(max_climb_rate=2.0, max_sink_rate=3.0, max_vertical_accel=0.5,
                             max_flight_path_angle=math.radians(10))
    ref = AltitudeReference(1000.0, config=cfg)
    dt, alts, rates = 0.02, [], []
    for k in range(6000):
        a, r = ref.update(1100.0 if k < 3000 else 950.0, dt, 23.0)
        alts.append(a)
        rates.append(r)
    alts, rates = np.array(alts), np.array(rates)
    assert rates.max() == pytest.approx(2.0) and rates.min() == pytest.approx(-3.0)
    assert np.abs(np.diff(rates)).max() / dt <= 0.5 + 1e-9
    reach = np.argmax(alts >= 1100.0) * dt
    assert reach == pytest.approx(100 / 2.0 + 2.0 / 0.5, abs=0.1)  # cruise climb + the two ramps
    assert alts[:3000].max() == 1100.0 and alts[3000:].min() == 950.0
    # the flight-path angle binds at low airspeed: 15 m/s * sin(10 deg) = 2.6 < 3 m/s sink
    ref = AltitudeReference(1000.0, config=cfg)
    worst = min(ref.update(900.0, dt, 15.0)[1] for _ in range(3000))
    assert worst == pytest.approx(-15.0 * math.sin(math.radians(10)))


#: a made-up envelope: full-throttle climb 4 -> 1 m/s and idle sink 1 -> 3 m/s over 20..30 m/s
ENVELOPE = ClimbEnvelope((20.0, 25.0, 30.0), (-1.0, -2.0, -3.0), (4.0, 3.0, -0.5))


def test_climb_envelope_interpolates_and_clamps():
    """Linear in airspeed between the table's points, the end values beyond it, never below 0
    (at 30 m/s full throttle cannot hold level: no climb at all)."""
    assert ENVELOPE.rates(22.5) == pytest.approx((3.5, 1.5))
    assert ENVELOPE.rates(27.5) == pytest.approx((1.25, 2.5))
    assert ENVELOPE.rates(15.0) == pytest.approx((4.0, 1.0))
    assert ENVELOPE.rates(30.0) == (0.0, 3.0) == ENVELOPE.rates(40.0)


def test_envelope_bounds_the_rates_and_the_configured_limits_still_cap():
    """With an envelope the limits are min(configured, Va sin(gamma_max), margin x envelope):
    at 22.5 m/s and margin 0.9 the sink is 0.9 x 1.5 = 1.35 m/s (not 2.35 by the angle) and the
    climb 2.35 by the angle (0.9 x 3.5 = 3.15 is more); a configured 1.0 m/s sink still caps."""
    by_angle = 22.5 * math.sin(math.radians(6.0))
    ref = AltitudeReference(1000.0, config=LongitudinalConfig(envelope=ENVELOPE, envelope_margin=0.9))
    assert ref.limits(22.5) == pytest.approx((by_angle, 1.35))
    capped = AltitudeReference(1000.0, config=LongitudinalConfig(
        max_sink_rate=1.0, envelope=ENVELOPE, envelope_margin=0.9))
    assert capped.limits(22.5) == pytest.approx((by_angle, 1.0))
    assert AltitudeReference(1000.0).limits(22.5) == pytest.approx((by_angle, by_angle))


def test_a_lowered_rate_limit_is_braked_to_at_the_acceleration_limit():
    """A new commanded airspeed lowers the climb limit mid-climb (ENVELOPE: 0.9 x 3.5 at
    22.5 m/s, the floor 0.5 at 30 m/s): the climb rate brakes to it at 0.5 m/s^2, never
    faster (it was cut in one 50 ms step, 2.3 -> 0.5 m/s), and the target is still reached."""
    cfg = LongitudinalConfig(max_climb_rate=2.5, max_flight_path_angle=math.radians(10.0),
                             envelope=ENVELOPE, envelope_margin=0.9)
    ref, dt, rates = AltitudeReference(1000.0, config=cfg), 0.05, []
    for k in range(8000):
        rates.append(ref.update(1200.0, dt, 22.5 if k < 200 else 30.0)[1])
    rates = np.array(rates)
    assert rates[199] == pytest.approx(2.5)
    assert np.abs(np.diff(rates)).max() <= 0.5 * dt + 1e-12
    assert rates[200:].max() <= 2.5 and np.allclose(rates[281:400], 0.5)
    assert ref.altitude == 1200.0


def test_the_climb_limit_has_a_floor_where_full_throttle_cannot_climb():
    """At 30 m/s and beyond ENVELOPE climbs nothing at full throttle; the limit is then
    min_climb_rate (0.5 m/s: a higher leg is still climbed, trading airspeed), and no more than
    the configured rate."""
    ref = AltitudeReference(1000.0, config=LongitudinalConfig(envelope=ENVELOPE))
    assert ref.limits(30.0)[0] == pytest.approx(0.5) == ref.limits(40.0)[0]
    slow = AltitudeReference(1000.0, config=LongitudinalConfig(
        max_climb_rate=0.2, envelope=ENVELOPE))
    assert slow.limits(30.0)[0] == pytest.approx(0.2)
    for _ in range(4000):
        ref.update(1050.0, 0.05, 35.0)
    assert ref.altitude == 1050.0


def test_mission_guidance_descends_at_the_envelope_rate_of_the_commanded_airspeed():
    """The descent from 1100 m in a mission at 25 m/s follows the envelope at the commanded
    airspeed, not the measured one: passed a measured 30 m/s (idle sink 3 m/s there), the
    reference still sinks at no more than 0.9 x 2.0 = 1.8 m/s, and reaches it."""
    mission = load_mission(MISSIONS / "default.waypoints")
    plan = plan_mission(mission, Pose(0.0, 0.0, 0.0), 25.0)
    cfg = GuidanceConfig(longitudinal=LongitudinalConfig(envelope=ENVELOPE, envelope_margin=0.9))
    guide = MissionGuidance(plan, 1100.0, cfg)
    rates = [guide.update(0.05, (0.0, 0.0), (25.0, 0.0), 30.0, (0.0, 0.0)).climb_rate
             for _ in range(400)]
    assert min(rates) == pytest.approx(-1.8, abs=1e-9)


def test_replan_mid_flight_continues_from_the_aircraft():
    mission = load_mission(MISSIONS / "default.waypoints")
    plan = plan_mission(mission, Pose(0.0, 0.0, 0.0), 23.0)
    guide = MissionGuidance(plan, 1000.0)
    out = guide.update(0.05, (0.0, 0.0), (23.0, 0.0), 23.0, (0.0, 0.0))
    assert out.leg.item_index == 0 and out.reached == ()
    new = plan_mission(mission, Pose(300.0, 2.0, 0.0), 23.0, (0.0, 10.0), start_index=0)
    guide.replace_plan(new)
    out = guide.update(0.05, (300.0, 2.0), (23.0, 10.0), 23.0, (0.0, 10.0))
    assert out.lateral.s == pytest.approx(0.0, abs=1e-6) and out.leg.item_index == 0
    assert out.altitude == pytest.approx(1000.0)  # the altitude reference carries over
