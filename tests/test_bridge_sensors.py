"""Sensor models: noise statistics match the scenario's sigmas; draws are per-sensor and seeded.

Tolerances are sampling tolerances: the relative standard error of a standard deviation from n
independent samples is about 1/sqrt(2 n); each check allows at least 4 of those.
"""
import dataclasses
import math

import numpy as np
import pytest

from contract.atmosphere import isa_density, isa_pressure
from contract.rotation import quat_to_dcm
from sim_bridge.scenario import Scenario
from sim_bridge.sensors import (Ahrs, Barometer, Gnss, GaussMarkov, Imu, Magnetometer, PitotSensor,
                                SensorSuite, sensor_rng)

SENSORS = Scenario().sensors
FS = 120.0


def _rel_tol(n):
    return 4.0 / math.sqrt(2 * n)


def test_imu_white_noise_density_and_turn_on_bias():
    imu = Imu(SENSORS, seed=3, rate_hz=FS)
    n = 20000
    truth_w, truth_a = np.array([0.1, -0.2, 0.05]), np.array([0.0, 0.0, -9.81])
    g, a = zip(*(imu.measure(truth_w, truth_a) for _ in range(n)))
    g_err, a_err = np.array(g) - truth_w, np.array(a) - truth_a
    assert np.std(g_err, axis=0) == pytest.approx([0.005 * math.sqrt(FS)] * 3, rel=_rel_tol(n))
    assert np.std(a_err, axis=0) == pytest.approx([0.03 * math.sqrt(FS)] * 3, rel=_rel_tol(n))
    assert np.all(np.abs(imu.gyro.bias) <= 0.002) and np.all(np.abs(imu.accel.bias) <= 0.05)
    # the mean error is the turn-on bias (standard error sigma / sqrt(n))
    np.testing.assert_allclose(g_err.mean(axis=0), imu.gyro.bias, atol=4 * 0.055 / math.sqrt(n))


def test_mag_rotates_constant_field_and_adds_its_noise():
    mag = Magnetometer(SENSORS, seed=4)
    yaw90 = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])  # heading east
    m = np.array([mag.measure(yaw90) for _ in range(5000)])
    north, east, down = SENSORS.mag.field_ned_gauss
    # facing east, the field's north component points to the body's left (-y)
    np.testing.assert_allclose(m.mean(axis=0), [east, -north, down], atol=4 * 0.005 / math.sqrt(5000))
    assert np.std(m, axis=0) == pytest.approx([0.005] * 3, rel=_rel_tol(5000))


def test_baro_white_noise_and_random_walk():
    sc = SENSORS
    baro = Barometer(sc, seed=5)
    n, dt, h = 20000, 0.02, 1000.0
    p, alt = zip(*(baro.measure(h, dt) for _ in range(n)))
    alt = np.array(alt)
    # pressure and pressure altitude are the same ISA point
    assert isa_pressure(alt[7]) == pytest.approx(p[7], rel=1e-12)
    # increments: var = 2 white^2 + walk^2 dt
    inc_sigma = math.sqrt(2 * 0.3 ** 2 + 0.02 ** 2 * dt)
    assert np.std(np.diff(alt)) == pytest.approx(inc_sigma, rel=_rel_tol(n))
    # the drift is a random walk: its variance after t seconds is walk^2 t (checked over seeds)
    finals = []
    for seed in range(200):
        b = Barometer(sc, seed=seed)
        for _ in range(500):
            b.measure(h, dt)
        finals.append(b.drift_m)
    assert np.std(finals) == pytest.approx(0.02 * math.sqrt(500 * dt), rel=_rel_tol(200))


def test_pitot_differential_pressure_noise_and_scale():
    pitot = PitotSensor(SENSORS, seed=6)
    rho, va = isa_density(1000.0), 23.0
    q = np.array([pitot.measure(rho, va) for _ in range(10000)])
    assert q.mean() == pytest.approx(0.5 * rho * va * va, abs=4 * 1.0 / 100)
    assert q.std() == pytest.approx(1.0, rel=_rel_tol(10000))


def test_gauss_markov_variance_and_correlation():
    rng = sensor_rng(1, "test")
    gm = GaussMarkov(rng, np.array([0.8]), tau_s=30.0)
    dt, n = 0.2, 200000
    x = np.array([gm.step(dt)[0] for _ in range(n)])
    eff = n * dt / (2 * 30.0)        # about one independent sample per 2 tau
    assert x.std() == pytest.approx(0.8, rel=4 / math.sqrt(2 * eff))
    assert np.corrcoef(x[:-1], x[1:])[0, 1] == pytest.approx(math.exp(-dt / 30.0), abs=2e-3)


def test_gnss_latency_and_white_noise():
    # Gauss-Markov part off (it is checked above), so the mean error shows the latency exactly
    g = dataclasses.replace(SENSORS.gnss, pos_gm_h_m=0.0, pos_gm_v_m=0.0)
    gnss = Gnss(dataclasses.replace(SENSORS, gnss=g), seed=8, physics_rate_hz=FS)
    lat0, lon0 = math.radians(52.0), math.radians(-0.6)
    # truth moves north 1e-7 rad a frame; the fix must describe the frame 12 frames (0.1 s) ago
    north, alt, vels = [], [], []
    for k in range(24 * 4000):
        gnss.push(lat0 + 1e-7 * k, lon0, 1000.0 + k * 1e-3, np.array([23.0, 0.0, 0.0]))
        if k % 24 == 23:
            f = gnss.measure(0.2)
            north.append((f.lat_rad - (lat0 + 1e-7 * (k - 12))) * 6.3815e6)
            alt.append(f.alt_m - (1000.0 + (k - 12) * 1e-3))
            vels.append(f.vel_ned - [23.0, 0.0, 0.0])
    n = len(vels)
    assert np.std(vels, axis=0) == pytest.approx([0.1, 0.1, 0.2], rel=_rel_tol(n))
    # a one-frame latency error would bias north by 1e-7 * 6.38e6 = 0.64 m, altitude by 1 mm
    # against standard errors of 0.2 / sqrt(n) = 3 mm
    assert abs(np.mean(north)) < 0.02 and abs(np.mean(alt)) < 0.02
    assert np.std(north) == pytest.approx(0.2, rel=_rel_tol(n))
    assert np.std(alt) == pytest.approx(0.2, rel=_rel_tol(n))


def test_ahrs_attitude_noise():
    ahrs = Ahrs(SENSORS, seed=9)
    n = 20000
    e = np.array([ahrs.measure(np.array([0.1, 0.05, 3.1]), 0.02) for _ in range(n)])
    err = e - [0.1, 0.05, 3.1]
    err[:, 2] = (err[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.std(err[:, :2], axis=0) == pytest.approx([math.radians(0.3)] * 2, rel=_rel_tol(n))
    # heading: white 1 deg plus a slow Gauss-Markov 0.5 deg: increments see the white part
    assert np.std(np.diff(err[:, 2])) == pytest.approx(math.radians(1.0) * math.sqrt(2), rel=0.05)
    assert np.all(np.abs(e[:, 2]) <= math.pi)


def test_each_sensor_has_its_own_stream_and_the_seed_matters():
    lone = Imu(SENSORS, seed=11, rate_hz=FS)
    suite = SensorSuite(SENSORS, seed=11, physics_rate_hz=FS)
    suite.mag.measure(np.array([1.0, 0.0, 0.0, 0.0]))     # other sensors drawing changes nothing
    suite.baro.measure(1000.0, 0.02)
    z = np.zeros(3)
    np.testing.assert_array_equal(lone.measure(z, z)[0], suite.imu.measure(z, z)[0])
    other = Imu(SENSORS, seed=12, rate_hz=FS)
    assert not np.array_equal(Imu(SENSORS, 11, FS).measure(z, z)[0], other.measure(z, z)[0])


def test_quaternion_matrix_is_a_rotation():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    r = quat_to_dcm(q)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_mag_matches_the_rotation_matrix_for_any_attitude():
    quiet = dataclasses.replace(SENSORS, mag=dataclasses.replace(SENSORS.mag, noise_gauss=0.0))
    mag = Magnetometer(quiet, seed=1)
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        np.testing.assert_allclose(mag.measure(q), quat_to_dcm(q).T @ SENSORS.mag.field_ned_gauss,
                                   atol=1e-12)


def test_mag_is_bit_for_bit_the_field_rotated_by_contract_rotation():
    """The magnetometer's readings are bit for bit those of the matrix it wrote out before it
    used contract.rotation.quat_to_dcm (the bridge's sensor bytes must not change), that
    formula frozen here: 5000 random unit quaternions as Python floats (as the bridge passes
    them), the same seeded noise, m_body = R^T m_ned summed in one fixed order, ==."""
    from sim_bridge.sensors import _Normals
    mag, normals = Magnetometer(SENSORS, seed=3), _Normals(sensor_rng(3, "mag"), 3)
    fn, fe, fd = (float(c) for c in SENSORS.mag.field_ned_gauss)
    sigma = float(SENSORS.mag.noise_gauss)
    rng = np.random.default_rng(20261213)
    for q in rng.standard_normal((5000, 4)):
        q = tuple((q / np.linalg.norm(q)).tolist())
        w, x, y, z = q
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        nx, ny, nz = (sigma * v for v in normals.next())
        assert mag.measure(q) == (r00 * fn + r10 * fe + r20 * fd + nx,
                                  r01 * fn + r11 * fe + r21 * fd + ny,
                                  r02 * fn + r12 * fe + r22 * fd + nz)


def test_block_drawn_normals_are_the_per_call_draws():
    """The sensors draw in blocks of 1024 calls; every call still gets exactly the numbers a
    draw per call would give (across block boundaries), so readings are bit for bit the same."""
    from sim_bridge.sensors import _Normals
    blocks, per_call = _Normals(sensor_rng(5, "x"), 3), sensor_rng(5, "x")
    for _ in range(2500):
        assert blocks.next() == per_call.standard_normal(3).tolist()
