"""The bridge's truth of the mean wind (DEBUG_VECT ``WIND_MEAN``, sim_bridge/frames.py) against
JSBSim's own wind properties, in-process (no companion: the bridge holds trim)."""
from __future__ import annotations

import dataclasses

import numpy as np

from sim_bridge.bridge import Bridge, start_vehicle
from sim_bridge.fdm import FT
from sim_bridge.mavlink_io import MavlinkLink
from sim_bridge.scenario import Gust, Scenario, Turbulence

GUST = Gust(start_s=0.5, duration_s=1.0, peak_ned_mps=(-2.0, 3.0, -1.0))


class _Capture(MavlinkLink):
    """A link that keeps every datagram instead of sending it."""
    datagrams: list[bytes]

    def flush(self) -> None:
        self.datagrams.append(b"".join(self._queued))
        self._queued.clear()


def _scenario(severity: str) -> Scenario:
    sc = Scenario().with_overrides(wind_speed_mps=8.0, wind_from_deg=225.0, seed=3)
    wind = dataclasses.replace(sc.wind, gusts=(GUST,), turbulence=Turbulence(severity=severity))
    return dataclasses.replace(sc, wind=wind)


def _truth_winds(sc: Scenario, seconds: float):
    """(time_usec, total NED, mean NED) of every WIND_COV / WIND_MEAN pair the bridge sent."""
    from pymavlink.dialects.v20 import common as mavlink2
    fdm, tp = start_vehicle(sc)
    link = _Capture(("127.0.0.1", 0), None)
    link.datagrams = []
    try:
        Bridge(sc, fdm, link, tp.controls, tp.theta, "hold-trim").run(seconds)
    finally:
        link.close()
    mav = mavlink2.MAVLink(None)
    total, mean = [], []
    for data in link.datagrams:
        for m in mav.parse_buffer(data) or []:
            if m.get_srcComponent() != 201:
                continue
            if m.get_type() == "WIND_COV":
                total.append((m.time_usec, [m.wind_x, m.wind_y, m.wind_z]))
            elif m.get_type() == "DEBUG_VECT" and m.name == "WIND_MEAN":
                mean.append((m.time_usec, [m.x, m.y, m.z]))
    assert [t for t, _ in total] == [t for t, _ in mean], "one WIND_MEAN with every WIND_COV"
    return (np.array([t for t, _ in total]), np.array([w for _, w in total]),
            np.array([w for _, w in mean]))


def _steady_plus_gust(sc: Scenario, t_us: np.ndarray) -> np.ndarray:
    """The wind the bridge set for the step into each frame: at t - 1/fs (frame 0: steady)."""
    from contract.wind import wind_from
    steady = wind_from(sc.wind.speed_mps, sc.wind.from_deg)
    t_set = np.maximum(np.round(t_us * sc.physics_rate_hz / 1e6) - 1, 0) / sc.physics_rate_hz
    return np.array([steady + np.array(GUST.velocity(t)) for t in t_set])


def test_without_turbulence_the_mean_wind_is_the_total_wind_and_steady_plus_gust():
    """A gust, no turbulence: WIND_MEAN equals WIND_COV frame by frame and both the steady wind
    plus the gust at the setting time, to float32 rounding (1e-5 m/s)."""
    sc = _scenario("none")
    t_us, total, mean = _truth_winds(sc, 2.0)
    assert len(t_us) == 20
    want = _steady_plus_gust(sc, t_us)
    assert np.max(np.abs(want - want[0])) > 2.5, "the gust is sampled"
    np.testing.assert_allclose(mean, want, rtol=0.0, atol=1e-5)
    np.testing.assert_allclose(total, mean, rtol=0.0, atol=1e-5)


def test_with_turbulence_only_the_total_wind_has_it():
    """Moderate turbulence: WIND_MEAN is still the steady wind plus the gust; WIND_COV differs
    from it by the turbulence (JSBSim's total-wind includes turb-*-fps, wind-*-fps does not)."""
    sc = _scenario("moderate")
    t_us, total, mean = _truth_winds(sc, 2.0)
    np.testing.assert_allclose(mean, _steady_plus_gust(sc, t_us), rtol=0.0, atol=1e-5)
    assert np.max(np.abs(total - mean)[2:]) > 0.05


def test_jsbsim_wind_properties_total_includes_turbulence_wind_does_not():
    """What frames.py relies on, on this JSBSim: ``atmosphere/wind-*-fps`` holds the wind set
    (steady + gusts), ``atmosphere/total-wind-*-fps`` is it plus ``atmosphere/turb-*-fps``
    (JSBSim's own gust and cosine gust, unused, are zero)."""
    sc = _scenario("moderate")
    fdm, _ = start_vehicle(sc)
    set_wind = np.array([1.5, -4.0, 0.5])
    fdm.set_steady_wind_ned(set_wind)
    axes = ("north", "east", "down")
    turb_seen = 0.0
    for _ in range(60):
        fdm.step()
        ex = fdm.exec
        wind = np.array([ex[f"atmosphere/wind-{a}-fps"] for a in axes]) * FT
        total = np.array([ex[f"atmosphere/total-wind-{a}-fps"] for a in axes]) * FT
        turb = np.array([ex[f"atmosphere/turb-{a}-fps"] for a in axes]) * FT
        gust = np.array([ex[f"atmosphere/gust-{a}-fps"] for a in axes]) * FT
        np.testing.assert_allclose(wind, set_wind, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(total, wind + turb, rtol=0.0, atol=1e-9)
        assert np.all(gust == 0.0)
        np.testing.assert_allclose(fdm.state().wind_ned, total, rtol=0.0, atol=1e-12)
        turb_seen = max(turb_seen, float(np.max(np.abs(turb))))
    assert turb_seen > 0.05
