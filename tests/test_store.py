"""The companion's on-disk vehicle state (companion.store): round trip, atomic writes, refusal of
damaged and foreign files naming the file and key, DO_JUMP counters that resume a loop where it
stood, and a core restored from the store of another that flies on (in process, no UDP)."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from companion.flight.mission_files import load_mission
from companion.flight.planner import AIRSPEED, SpeedSetting, flight_sequence
from companion.mission import Mission
from companion.store import (FILE_NAME, StateStore, StoreError, VehicleState, load, save,
                             to_json)
from tests.inprocess_loop import DEFAULT_MISSION, bridge_for, run_frames, started_core

ROOT = Path(__file__).resolve().parent.parent
JUMPS = ROOT / "missions" / "jump_speed.waypoints"


def _state(**kw) -> VehicleState:
    items = load_mission(JUMPS).items
    base = VehicleState(items=items, home=(52.0722, -0.6161, 100.0), current=3,
                        jumps_left={4: 0}, armed=True, mode="AUTO", sim_time_us=12_500_000)
    return replace(base, **kw)


def test_round_trip_keeps_every_field_and_nan_positions(tmp_path):
    path = tmp_path / FILE_NAME
    state = _state()
    state = replace(state, items=(replace(state.items[0], x=math.nan, y=math.nan),)
                    + state.items[1:])
    save(path, state)
    back = load(path)
    assert to_json(back) == to_json(state)
    assert replace(back, items=state.items) == state
    # DO_* items have no position: NaN in memory, null in the file (strict JSON)
    assert math.isnan(back.items[0].x)
    doc = json.loads(path.read_text())
    assert doc["mission"][0]["x"] is None and doc["format"] == "mpflight-vehicle-state"
    assert load(tmp_path / "missing.json") is None


def test_parameters_round_trip_and_a_file_without_them_loads(tmp_path):
    path = tmp_path / FILE_NAME
    state = replace(_state(), params={"AIRSPEED_CRUISE": 25.0, "EST_TYPE": 1.0})
    save(path, state)
    assert load(path).params == {"AIRSPEED_CRUISE": 25.0, "EST_TYPE": 1.0}
    doc = to_json(state)
    del doc["params"]                       # written before the parameters were stored
    path.write_text(json.dumps(doc))
    assert load(path).params == {}


def test_write_is_atomic_and_skips_unchanged_states(tmp_path, monkeypatch):
    store = StateStore(tmp_path / FILE_NAME)
    assert store.write(_state())
    assert not store.write(_state(sim_time_us=99))      # only the time differs: not written
    nan = _state(items=(replace(_state().items[0], x=math.nan),) + _state().items[1:])
    assert store.write(nan) and not store.write(replace(nan, items=tuple(
        replace(it) for it in nan.items)))              # NaN positions equal as written
    assert store.write(_state(current=5)) and store.writes == 3
    before = store.path.read_bytes()

    def broken(src, dst):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError):
        store.write(_state(current=6))
    # the old file is whole and no temporary file is left behind
    assert store.path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [FILE_NAME]


def _doc() -> dict:
    return to_json(_state())


@pytest.mark.parametrize("change, key, what", [
    (lambda d: d.update(format="qgc-plan"), "format", "not a vehicle state file"),
    (lambda d: d.update(version=7), "version", "expected 1"),
    (lambda d: d.pop("armed"), "armed", "missing"),
    (lambda d: d.update(armed="yes"), "armed", "expected bool"),
    (lambda d: d["mission"][2].update(x="52.1"), "mission[2].x", "expected a number or null"),
    (lambda d: d["mission"][2].update(x=123.0), "mission[2]", "latitude"),
    (lambda d: d["mission"][4].update(param1=40.0), "mission[4]", "DO_JUMP"),
    (lambda d: d["mission"][1].update(color=3), "mission[1].color", "unknown key"),
    (lambda d: d.update(current=9), "current", "not an item index"),
    (lambda d: d.update(mode="ACRO"), "mode", "unknown mode"),
    (lambda d: d.update(jumps_left={"2": 1}), "jumps_left.2", "not the index of a DO_JUMP"),
    (lambda d: d.update(home={"lat_deg": 52.0, "lon_deg": 500.0, "alt_amsl_m": 1.0}),
     "home.lon_deg", "expected a number in"),
    (lambda d: d.update(params=[1, 2]), "params", "expected an object"),
    (lambda d: d.update(params={"EST_TYPE": "kf"}), "params.EST_TYPE", "expected a number"),
])
def test_a_damaged_store_is_refused_naming_the_file_and_key(tmp_path, change, key, what):
    doc = _doc()
    change(doc)
    path = tmp_path / FILE_NAME
    path.write_text(json.dumps(doc))
    with pytest.raises(StoreError) as err:
        load(path)
    assert str(err.value).startswith(f"{path}: {key}: ")
    assert what in str(err.value)
    assert err.value.key == key


@pytest.mark.parametrize("content, what", [
    (b'{"format": "mpflight-vehicle-state", "version": 1,\n "mission": [', "not JSON: "),
    (b"\xff\xfe\x00garbage", "not UTF-8"),
    (b"[1, 2, 3]", "expected a JSON object"),
    (b'{"x": NaN}', "NaN is not a JSON number"),
])
def test_a_file_that_is_no_json_object_is_refused_naming_the_file(tmp_path, content, what):
    path = tmp_path / FILE_NAME
    path.write_bytes(content)
    with pytest.raises(StoreError, match=what) as err:
        load(path)
    assert str(err.value).startswith(str(path))
    if what == "not JSON: ":
        assert "line 2" in str(err.value)


def test_companion_with_a_damaged_store_starts_without_it_and_says_so(tmp_path):
    path = tmp_path / FILE_NAME
    doc = _doc()
    doc["mission"][3]["command"] = 9999
    path.write_text(json.dumps(doc))
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "--bridge-port", "127.0.0.1:0", "--gcs-port",
         "127.0.0.1:0", "--gcs-target", "none", "--controller", "pid", "--estimator", "none",
         "--no-log", "--state-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("READY ")
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert f"{path}: mission[3]: " in err and "starting without the stored state" in err
    assert (tmp_path / (FILE_NAME + ".refused")).read_text() == json.dumps(doc)
    # it then kept its own (empty, disarmed) state, written on its clean exit
    fresh = load(path)
    assert fresh.items == () and not fresh.armed and fresh.clean_exit


def test_jump_counters_resume_a_loop_where_it_stood():
    """From every point of the flight sequence, the counters recorded there plus the item give
    the same remaining sequence as the uninterrupted flight (loop taken twice in all)."""
    base = load_mission(JUMPS)
    items = list(base.items)
    items[4] = replace(items[4], param2=2.0)        # DO_JUMP to item 1, repeated twice
    mission = Mission(base.home_lat, base.home_lon, base.home_alt, tuple(items))
    cruise = SpeedSetting(AIRSPEED, 23.0)
    counters: list[dict[int, int]] = []
    full = flight_sequence(mission, 0, cruise, counters=counters)
    assert [i for i, _ in full] == [1, 2, 3, 1, 2, 3, 1, 2, 3, 6, 7]
    assert [c[4] for c in counters] == [2, 2, 2, 1, 1, 1, 0, 0, 0, 0, 0]
    for k, (index, speed) in enumerate(full):
        rest = flight_sequence(mission, index, speed, jumps_left=counters[k])
        assert [i for i, _ in rest] == [i for i, _ in full[k:]], k
    # without the counters a restart in the loop's second pass would fly all three passes
    assert len(flight_sequence(mission, 1, cruise)) == 11 and len(full[3:]) == 8


def test_a_core_restored_from_another_cores_store_flies_on_from_its_item(tmp_path):
    mission = load_mission(DEFAULT_MISSION)
    sc, fdm, enc, link = bridge_for(mission, seed=5)
    first = started_core(mission)
    first.store = StateStore(tmp_path / FILE_NAME)
    run_frames(first, fdm, enc, link, 120)                  # 1 s: armed, AUTO, item 0
    first.nav.set_current(1)                                 # as MISSION_SET_CURRENT does
    run_frames(first, fdm, enc, link, 12, first=120)
    stored = load(tmp_path / FILE_NAME)
    assert (stored.current, stored.armed, stored.mode, stored.clean_exit) == (1, True, "AUTO", False)
    assert stored.items == tuple(mission.items)
    assert stored.home == (mission.home_lat, mission.home_lon, mission.home_alt)

    from companion.controllers import PidController
    from companion.core import Core
    second = Core(PidController())
    second.restore(stored)
    assert second.nav.vehicle.armed and second.nav.vehicle.mode.name == "AUTO"
    assert second.link.missions.items == list(mission.items)   # what a download serves
    sent = run_frames(second, fdm, enc, link, 120 * 75, first=132)
    from companion.link.endpoint import Parser
    p = Parser()
    reached = [r.msg.seq for peer, f in sent if peer == "gcs" for r in p.parse(f)
               if r.msg.get_type() == "MISSION_ITEM_REACHED"]
    # item 1 is about 1.3 km from the start: reached within 75 s; item 0 is never flown again
    assert reached[:1] == [1]
