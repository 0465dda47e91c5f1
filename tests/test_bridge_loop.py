"""The bridge loop in-process: wind truth consistency, gusts, seeded turbulence, start position."""
import dataclasses
import math

import numpy as np
import pytest

from contract.rotation import quat_to_dcm
from sim_bridge.bridge import Bridge, start_vehicle, turbulence_seed
from sim_bridge.mavlink_io import MavlinkLink
from sim_bridge.scenario import Gust, Scenario, Turbulence, parse_scenario
from sim_bridge.trim import air_velocity_body


def _fly(sc: Scenario, duration: float):
    fdm, tp = start_vehicle(sc)
    link = MavlinkLink(("127.0.0.1", 0), None)      # nobody to send to: encode only
    try:
        result = Bridge(sc, fdm, link, tp.controls, tp.theta, "hold-trim").run(duration)
    finally:
        link.close()
    return fdm, result


def test_steady_westerly_truth_wind_and_ground_minus_air_velocity():
    sc = Scenario().with_overrides(wind_speed_mps=10.0, wind_from_deg=270.0)
    fdm, tp = start_vehicle(sc)
    fdm.set_controls(tp.controls)
    worst_wind, worst_triangle = 0.0, 0.0
    for _ in range(600):                             # 5 s
        fdm.step()
        s = fdm.state()
        worst_wind = max(worst_wind, np.max(np.abs(s.wind_ned - [0.0, 10.0, 0.0])))
        air_ned = quat_to_dcm(s.quat) @ air_velocity_body(s.airspeed, s.alpha, s.beta)
        worst_triangle = max(worst_triangle, np.max(np.abs(s.vel_ned - air_ned - s.wind_ned)))
    assert worst_wind < 0.01
    assert worst_triangle < 0.01


def test_start_position_is_the_scenarios():
    sc = Scenario()
    fdm, _ = start_vehicle(sc)
    s = fdm.state()
    assert math.degrees(s.lat_rad) == pytest.approx(sc.start.lat_deg, abs=1e-9)
    assert math.degrees(s.lon_rad) == pytest.approx(sc.start.lon_deg, abs=1e-9)
    assert s.alt_m == pytest.approx(sc.start.alt_m, abs=1e-6)
    assert s.airspeed == pytest.approx(sc.start.airspeed_mps, abs=1e-3)


def test_one_minus_cosine_gust_reaches_the_aircraft():
    gust = Gust(start_s=1.0, duration_s=2.0, peak_ned_mps=(0.0, 3.0, -1.0))
    sc = Scenario()
    sc = dataclasses.replace(sc, wind=dataclasses.replace(sc.wind, gusts=(gust,)))
    fdm, result = _fly(sc, 2.0)
    # the wind of the last frame stepped (k = 239) is the gust at t = 239/120 s
    expected = np.array(gust.velocity(239 / 120))
    assert expected[1] > 2.9
    np.testing.assert_allclose(result.end.wind_ned, expected, atol=1e-6)


def test_dryden_turbulence_is_seeded_and_deterministic():
    text = "seed = {seed}\n[wind]\nspeed_mps = 5\n[wind.turbulence]\nseverity = \"moderate\"\n"
    ends = []
    for seed in (7, 7, 8):
        _, result = _fly(parse_scenario(text.format(seed=seed)), 3.0)
        ends.append(result.end)
    steady = np.array([0.0, 5.0, 0.0])
    assert np.max(np.abs(ends[0].wind_ned - steady)) > 0.1          # there is turbulence
    np.testing.assert_array_equal(ends[0].wind_ned, ends[1].wind_ned)
    np.testing.assert_array_equal(ends[0].vel_ned, ends[1].vel_ned)
    assert not np.array_equal(ends[0].wind_ned, ends[2].wind_ned)
    assert turbulence_seed(7) != turbulence_seed(8)
    assert Turbulence().severity == "none"


def test_wind_at_20ft_sets_the_turbulence_only_at_low_altitude(caplog):
    """JSBSim's MIL-F-8785C turbulence takes its intensity from the wind at 20 ft only below
    2000 ft above sea level: at the missions' 1000 m the truth wind
    after 10 s of light turbulence is bit for bit the same whether ``wind_at_20ft_mps`` is 0.5
    or the severity's 7.7 m/s, and
    the bridge warns that the key does nothing there (naming it); at 250 m the two differ by
    more than 0.05 m/s and nothing is said."""
    text = ("seed = 3\n[start]\nalt_m = {alt}\n[wind.turbulence]\nseverity = \"light\"\n"
            "wind_at_20ft_mps = {w20}\n")
    for alt, same in ((1000.0, True), (250.0, False)):
        winds = []
        for w20 in (0.5, -1.0):
            caplog.clear()
            _, result = _fly(parse_scenario(text.format(alt=alt, w20=w20)), 10.0)
            winds.append(result.end.wind_ned)
            warned = [r.getMessage() for r in caplog.records
                      if "wind.turbulence.wind_at_20ft_mps" in r.getMessage()]
            assert len(warned) == (1 if same and w20 >= 0 else 0), (alt, w20, warned)
        assert np.max(np.abs(winds[1])) > 0.1                    # there is turbulence
        if same:
            np.testing.assert_array_equal(winds[0], winds[1])
        else:
            assert np.max(np.abs(winds[0] - winds[1])) > 0.05, winds


@pytest.mark.parametrize("rate", [1.0, 5.0, 7.3, 50.0, 120.0])
def test_schedule_is_floor_of_k_r_over_fs(rate):
    from sim_bridge.frames import Schedule
    sched = Schedule(rate, 120.0)
    due = [k for k in range(1200) if sched.due(k)]
    ref = [k for k in range(1200)
           if k == 0 or math.floor(k * rate / 120 + 1e-9) > math.floor((k - 1) * rate / 120 + 1e-9)]
    assert due == ref
    assert len(due) == math.ceil(10 * rate - 1e-9)          # 10 s: rate per second
    assert Schedule(0.0, 120.0).due(0) is False


def test_realtime_without_commands_engages_the_failsafe_after_its_timeout():
    sc = Scenario().with_overrides(lockstep=False, speedup=100.0)
    fdm, tp = start_vehicle(sc)
    link = MavlinkLink(("127.0.0.1", 0), None)
    try:
        bridge = Bridge(sc, fdm, link, tp.controls, tp.theta, "realtime")
        result = bridge.run(2.0)
    finally:
        link.close()
    assert bridge.failsafe.engagements == 1
    # engaged in the first frame past failsafe.timeout_s = 0.5 s without a command
    assert bridge.failsafe.engaged_at == pytest.approx(0.5 + 1 / 120, abs=1e-9)
    assert abs(math.degrees(result.end.euler[0])) < 3.0     # wings level
