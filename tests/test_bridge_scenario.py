"""Scenario files: defaults are reference/sensors.md, errors name the file and the dotted key."""
import dataclasses
from pathlib import Path

import pytest

from sim_bridge.scenario import (Gust, Scenario, ScenarioError, Start, key_table, load_scenario,
                                 parse_scenario)

ROOT = Path(__file__).resolve().parents[1]


def test_defaults_are_the_reference_sensor_suite():
    s = Scenario().sensors
    assert (s.gnss.rate_hz, s.gnss.latency_s) == (5.0, 0.1)
    assert (s.gnss.pos_gm_h_m, s.gnss.pos_gm_v_m, s.gnss.pos_gm_tau_s, s.gnss.pos_white_m) == \
        (0.8, 1.5, 30.0, 0.2)
    assert (s.gnss.vel_h_mps, s.gnss.vel_v_mps) == (0.1, 0.2)
    assert (s.airspeed.rate_hz, s.airspeed.noise_pa, s.airspeed.scale_error) == (50.0, 1.0, 0.0)
    assert (s.baro.rate_hz, s.baro.noise_m, s.baro.random_walk_m) == (50.0, 0.3, 0.02)
    assert (s.gyro.noise_density, s.gyro.turn_on_bias) == (0.005, 0.002)
    assert (s.accel.noise_density, s.accel.turn_on_bias) == (0.03, 0.05)
    assert (s.mag.rate_hz, s.mag.noise_gauss) == (50.0, 0.005)
    a = s.attitude
    assert (a.rate_hz, a.roll_pitch_deg, a.heading_deg, a.heading_gm_deg, a.heading_gm_tau_s) == \
        (50.0, 0.3, 1.0, 0.5, 100.0)
    assert Scenario().physics_rate_hz == 120.0


def test_shipped_default_file_is_the_defaults_and_windy_example_loads():
    default = load_scenario(ROOT / "missions" / "default.toml")
    assert dataclasses.replace(default, source="<defaults>") == Scenario()
    windy = load_scenario(ROOT / "missions" / "windy.toml")
    assert windy.wind.speed_mps == 10.0 and windy.wind.turbulence.severity == "moderate"
    assert len(windy.wind.gusts) == 2


@pytest.mark.parametrize("text, key", [
    ("[wind]\nspeed = 3\n", "wind.speed"),
    ("[[wind.gusts]]\nstart_s = 1\n[[wind.gusts]]\ndurations = 2\n", r"wind\.gusts\[1\]\.durations"),
    ("[[wind.gusts]]\nstart_s = 1\n[[wind.gusts]]\nduration_s = 0\n", r"wind\.gusts\[1\]\.duration_s"),
    ("[start]\nalt_m = \"high\"\n", "start.alt_m"),
    ("[start]\nairspeed_mps = 80\n", "start.airspeed_mps"),
    ("seed = true\n", "seed"),
    ("[lockstep]\nresends = 1.5\n", "lockstep.resends"),
    ("[wind.turbulence]\nseverity = \"strong\"\n", "wind.turbulence.severity"),
    ("[sensors.mag]\nfield_ned_gauss = [0.2, 0.0]\n", "sensors.mag.field_ned_gauss"),
    ("[sensors.gyro]\nnoise_density = nan\n", "sensors.gyro.noise_density"),
    ("[rates]\nvfr_hud_hz = 500\n", "rates.vfr_hud_hz"),
    ("sensors = 3\n", "sensors"),
])
def test_bad_values_name_file_and_dotted_key(text, key):
    with pytest.raises(ScenarioError, match=rf"^bad\.toml: {key}: "):
        parse_scenario(text, "bad.toml")


def test_unreadable_and_invalid_toml_name_the_file(tmp_path):
    with pytest.raises(ScenarioError, match="missing.toml: cannot read"):
        load_scenario(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[wind\nspeed_mps = 1\n")
    with pytest.raises(ScenarioError, match="broken.toml: not valid TOML"):
        load_scenario(broken)


def test_overrides_are_validated_like_file_values():
    sc = Scenario().with_overrides(seed=9, wind_speed_mps=6.0, wind_from_deg=-90.0, speedup=0.5,
                                   lockstep=False)
    assert (sc.seed, sc.wind.speed_mps, sc.wind.from_deg, sc.lockstep.speedup) == (9, 6.0, 270.0, 0.5)
    with pytest.raises(ScenarioError, match="command line: wind.speed_mps"):
        Scenario().with_overrides(wind_speed_mps=90.0)
    with pytest.raises(ScenarioError, match="command line: lockstep.speedup"):
        Scenario().with_overrides(speedup=0.0, lockstep=False)
    # in lockstep --speedup is the pace's ceiling; the realtime (lost-link) pace stays the file's
    paced = Scenario().with_overrides(speedup=4.0).lockstep
    assert (paced.pace, paced.speedup) == (4.0, 1.0)
    with pytest.raises(ScenarioError, match="command line: lockstep.pace"):
        Scenario().with_overrides(speedup=0.0)
    sc = Scenario().with_overrides(turbulence="light", start=Start(10.0, 20.0, 300.0, 25.0, 90.0))
    assert sc.wind.turbulence.severity == "light" and sc.start.alt_m == 300.0
    with pytest.raises(ScenarioError, match="command line: wind.turbulence.severity"):
        Scenario().with_overrides(turbulence="gale")
    with pytest.raises(ScenarioError, match="command line: start.alt_m"):
        Scenario().with_overrides(start=Start(10.0, 20.0, 20000.0, 25.0, 90.0))


def test_to_toml_is_a_complete_scenario_file():
    windy = load_scenario(ROOT / "missions" / "windy.toml")
    for sc in (Scenario(), windy, windy.with_overrides(seed=3, turbulence="severe")):
        back = parse_scenario(sc.to_toml())
        assert back.digest() == sc.digest() and back.wind.gusts == sc.wind.gusts


def test_one_minus_cosine_gust_shape():
    g = Gust(start_s=10.0, duration_s=4.0, peak_ned_mps=(2.0, -4.0, 1.0))
    assert g.velocity(9.99) == (0.0, 0.0, 0.0) and g.velocity(14.01) == (0.0, 0.0, 0.0)
    assert g.velocity(12.0) == pytest.approx((2.0, -4.0, 1.0), abs=1e-12)
    assert g.velocity(11.0) == pytest.approx((1.0, -2.0, 0.5), abs=1e-12)   # half way up
    assert g.velocity(10.0) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_docs_list_every_scenario_key():
    text = (ROOT / "docs" / "bridge.md").read_text()
    missing = [key for key, _, _ in key_table() if f"`{key}`" not in text]
    assert not missing, f"docs/bridge.md lacks {missing}"


def test_digest_identifies_the_values_not_the_file():
    a = parse_scenario("seed = 3\n", "a.toml")
    assert a.digest() == parse_scenario("seed = 3\n", "b.toml").digest()
    assert a.digest() != parse_scenario("seed = 4\n", "a.toml").digest()
    assert a.digest() != a.with_overrides(wind_speed_mps=1.0).digest()
    assert len(a.digest()) == 8
