"""`mpflight fly/sitl --scenario FILE`: a user's bridge scenario (wind, gusts, sensors, rates)
under a mission flight, with the command line's start, wind, turbulence and seed on top."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from companion.logread import FlightLogReader
from mpflight.pair import flight_scenario
from sim_bridge.scenario import Scenario, ScenarioError, Start, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
WINDY = ROOT / "missions" / "windy.toml"
START = Start(-35.36, 149.16, 700.0, 23.0, 45.0)


def test_the_file_keeps_its_values_and_the_command_line_replaces_only_what_it_gives():
    text, sc = flight_scenario(START, base=WINDY)
    windy = parse_scenario(WINDY.read_text(), str(WINDY))
    assert sc.seed == windy.seed == 7
    assert sc.wind == windy.wind                       # steady wind, gusts, turbulence
    assert sc.sensors == windy.sensors                 # the airspeed scale error
    assert (sc.start.lat_deg, sc.start.alt_m, sc.start.heading_deg) == (-35.36, 700.0, 45.0)
    assert parse_scenario(text).digest() == sc.digest()   # the text is the scenario flown
    _, over = flight_scenario(START, base=WINDY, seed=3, wind=(4.0, 450.0),
                              turbulence="none", realtime=True, speedup=2.5)
    assert (over.seed, over.wind.speed_mps, over.wind.from_deg) == (3, 4.0, 90.0)
    assert over.wind.turbulence.severity == "none"
    assert over.wind.gusts == windy.wind.gusts         # not given: the file's
    assert (over.lockstep.enabled, over.lockstep.speedup) == (False, 2.5)


def test_without_a_file_the_defaults_are_flown():
    _, sc = flight_scenario(START)
    assert sc.seed == Scenario().seed and sc.wind == Scenario().wind
    assert sc.sensors == Scenario().sensors and sc.rates == Scenario().rates


def test_a_bad_scenario_file_names_the_file_and_key_before_anything_flies(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[wind]\nspeed_mps = 12.0\n[sensors.gnss]\nrate_hz = "often"\n')
    with pytest.raises(ScenarioError, match=r"bad\.toml.*sensors\.gnss\.rate_hz"):
        flight_scenario(START, base=bad)
    log = tmp_path / "run.mcap"
    run = subprocess.run([sys.executable, "-m", "mpflight", "fly", "--scenario", str(bad),
                          "--log", str(log)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert "bad.toml" in run.stderr and "sensors.gnss.rate_hz" in run.stderr, run.stderr
    assert list(tmp_path.iterdir()) == [bad]           # no log, no scenario, no state written


def test_sitl_flies_the_scenario_file(sitl, tmp_path):
    """An easterly of 8 m/s and GPS at 10 Hz from the file reach the bridge: truth wind
    (0, -8, 0) m/s NED within 0.01, HIL_GPS at 10 Hz, and the run metadata says what flew."""
    world = tmp_path / "world.toml"
    world.write_text("seed = 11\n[wind]\nspeed_mps = 8.0\nfrom_deg = 90.0\n"
                     "[sensors.gnss]\nrate_hz = 10.0\n")
    gcs = sitl(scenario_file=world, controller="pid", estimator="none")
    gcs.wait_message("HEARTBEAT", condition=lambda m: gcs.sim_time_s >= 12.0, timeout=30.0,
                     what="12 s of simulation")
    gcs.pair.stop()
    reader = FlightLogReader(gcs.log)
    winds = [w["wind_ned_mps"] for _, w in reader.json_messages("/truth/wind")]
    assert len(winds) > 50
    for north, east, down in winds:
        assert abs(north) < 0.01 and abs(east + 8.0) < 0.01 and abs(down) < 0.01
    gps = [t for t, _ in reader.json_messages("/mavlink/in/HIL_GPS")]
    rate = (len(gps) - 1) / ((gps[-1] - gps[0]) * 1e-9)
    assert rate == pytest.approx(10.0, abs=0.2)
    run = dict(reader.metadata())["run"]
    assert (run["seed"], run["wind"], run["turbulence"]) == ("11", "8@90", "none")
