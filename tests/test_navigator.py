"""Navigator mission progress: MISSION_ITEM_REACHED for every item, DO_* items included, in the
order the sequence passes them (DO_JUMP loops), and COMPLETE when the hold leg begins."""
from __future__ import annotations

from types import SimpleNamespace as NS

import pytest

from companion.flight.mission_files import load_mission
from companion.link.params import Registry
from companion.link.vehicle import Home, Vehicle
from companion.link.wire import make_mav, mavlink2
from companion.navigator import Navigator, NavState
from tests.inprocess_loop import ROOT


def _out(item_index, kind="waypoint", reached=()):
    return NS(leg=NS(item_index=item_index, kind=kind), reached=tuple(reached))


def test_do_items_are_reached_when_passed_and_the_mission_completes():
    mission = load_mission(ROOT / "missions" / "jump_speed.waypoints")
    # items: 0 DO_CHANGE_SPEED, 1-3 WP, 4 DO_JUMP (to item 1, once), 5 DO_CHANGE_SPEED, 6 WP, 7 RTL
    kinds = [it.command for it in mission.items]
    assert kinds == [178, 16, 16, 16, 177, 178, 16, 20]
    assert (mission.items[4].param1, mission.items[4].param2) == (1, 1)
    vehicle = Vehicle(make_mav())
    nav = Navigator(vehicle, Registry(), Home(mission.home_lat, mission.home_lon, mission.home_alt))
    nav.load_mission(list(mission.items))
    nav.start_mission(0, len(mission.items) - 1)
    flown = [1, 2, 3, 1, 2, 3, 6, 7]      # the flight sequence with the jump back to item 1
    nav._progress(_out(flown[0]))
    for prev, leg in zip(flown, flown[1:]):
        nav._progress(_out(leg, reached=[prev]))
    nav._progress(_out(7, kind="hold", reached=[7]))
    assert nav.reached == [0, 1, 2, 3, 1, 2, 3, 4, 5, 6, 7]
    assert sorted(set(nav.reached)) == list(range(len(mission.items)))
    assert nav.completed and vehicle.mission_state == mavlink2.MISSION_STATE_COMPLETE
    sent = vehicle.drain(0)
    assert [m.seq for m in sent if m.get_type() == "MISSION_ITEM_REACHED"] == nav.reached


def _flying_navigator(wind: tuple[float, float]) -> tuple[Navigator, NavState]:
    """A Navigator flying the default mission, planned (first update) in ``wind`` (N, E m/s)."""
    mission = load_mission(ROOT / "missions" / "default.waypoints")
    nav = Navigator(Vehicle(make_mav()), Registry(),
                    Home(mission.home_lat, mission.home_lon, mission.home_alt))
    nav.load_mission(list(mission.items))
    nav.start_mission(0, len(mission.items) - 1)
    state = NavState(north=0.0, east=0.0, altitude=mission.home_alt + 100.0, vn=23.0, ve=0.0,
                     climb_rate=0.0, airspeed=23.0, lat_deg=mission.home_lat,
                     lon_deg=mission.home_lon)
    nav.update(0.02, state, wind)
    assert nav.replans == 0 and nav.guidance is not None
    return nav, state


@pytest.mark.parametrize("new, replans", [
    ((0.0, 11.2), True),      # 1.2 m/s stronger: beyond the 1 m/s threshold
    ((0.0, 10.9), False),     # 0.9 m/s stronger
    ((0.0, 7.5), False),      # 2.5 m/s weaker: within the 3 m/s a weaker wind is given
    ((0.0, 6.5), True),       # 3.5 m/s weaker
    ((10.0, 0.0), False),     # direction alone: the same turn radius
])
def test_the_navigator_replans_when_its_wind_estimate_changes_beyond_its_thresholds(new, replans):
    """Through Navigator.update (the wiring of replan_needed's thresholds: stronger 1 m/s,
    weaker 3 m/s, the values docs and tests/test_dubins.py state; a swap, or a weaker threshold
    left at its default, fails a row). A replan puts a new plan in place and remembers the wind
    it was planned for: the next update in the same wind does not replan again."""
    nav, state = _flying_navigator((0.0, 10.0))
    plan = nav.guidance.plan
    nav.update(0.02, state, new)
    assert nav.replans == int(replans)
    assert (nav.guidance.plan is not plan) is replans
    nav.update(0.02, state, new)
    assert nav.replans == int(replans)


def test_a_gcs_speed_change_sets_the_airspeed_the_climb_limits_are_taken_at():
    """DO_CHANGE_SPEED from a GCS (``change_speed``) gives the commanded airspeed, and guidance's
    climb and sink limits are those of that airspeed, not of the leg's own (23 m/s): the
    altitude reference's limits at the output airspeed are the ones it flew by (it was applied
    after guidance, so the limits stayed the leg's)."""
    nav, state = _flying_navigator((0.0, 0.0))
    assert nav.change_speed(0, 28.0) == mavlink2.MAV_RESULT_ACCEPTED
    ref = nav.guidance.altitude_ref
    seen = []
    real_limits = ref.limits
    ref.limits = lambda va: seen.append(va) or real_limits(va)
    out = nav.update(0.02, state, (0.0, 0.0))
    assert out.airspeed == 28.0 and seen == [28.0]
    assert real_limits(28.0) != real_limits(23.0)      # the envelope differs there


def test_the_airspeed_envelope_follows_its_parameters_and_the_altitude():
    """AIRSPEED_MIN set in flight reaches both the planner and guidance (a replan, as for the
    other planning parameters): the 23 m/s cruise is flown at the new 25 m/s floor and the turns
    are planned at it; a GCS speed change is judged against the floor where the aircraft is
    (SpeedConfig.floor: 21.2 m/s at this flight's 200 m AMSL, where 21.5 is flyable although below the
    22 m/s that AIRSPEED_MIN means at 1000 m)."""
    from companion.flight.dubins import min_turn_radius
    nav, state = _flying_navigator((0.0, 0.0))
    assert nav.change_speed(0, 21.5) == mavlink2.MAV_RESULT_ACCEPTED
    assert nav.change_speed(0, 20.5) == mavlink2.MAV_RESULT_DENIED
    nav.speed_override = None
    assert nav.params.set("AIRSPEED_MIN", 25.0) is None
    out = nav.update(0.02, state, (0.0, 0.0))
    assert out.airspeed == pytest.approx(nav.guidance.config.speed.floor(nav.guidance.altitude_ref.altitude))
    assert 24.0 < out.airspeed < 25.0              # 25 m/s at 1000 m is 24.1 at 200 m
    first = nav.guidance.plan.legs[0]
    bank = nav._configs()[0].bank_limit
    assert first.radius == pytest.approx(
        min_turn_radius(nav.guidance.config.speed.floor(first.altitude), 0.0, bank), rel=1e-9)
    assert nav.change_speed(0, 23.0) == mavlink2.MAV_RESULT_DENIED


def test_envelope_changes_after_the_mission_and_gcs_speeds_reach_guidance_and_the_planner():
    """AIRSPEED_MIN set after the mission's end (AUTO, completed: no replan follows) reaches
    guidance at once; a GCS DO_CHANGE_SPEED replans, so the turns are planned at the commanded
    28 m/s as guidance flies it (they were planned at the legs' 23)."""
    from companion.flight.dubins import min_turn_radius
    nav, state = _flying_navigator((0.0, 0.0))
    assert nav.change_speed(0, 28.0) == mavlink2.MAV_RESULT_ACCEPTED
    out = nav.update(0.02, state, (0.0, 0.0))
    bank = nav._configs()[0].bank_limit
    assert out.airspeed == 28.0
    assert nav.guidance.plan.legs[0].radius == pytest.approx(min_turn_radius(28.0, 0.0, bank))
    nav.speed_override, nav.completed = None, True
    assert nav.params.set("AIRSPEED_MIN", 25.0) is None
    out = nav.update(0.02, state, (0.0, 0.0))
    assert out.airspeed == pytest.approx(
        nav.guidance.config.speed.floor(nav.guidance.altitude_ref.altitude)) and out.airspeed > 24.0
