"""The summary's constraint-violation counts (companion/metrics.py) against an independent
per-sample computation (scipy's Rotation for the body axes and the Euler angles), on seeded
random truth samples many of which lie beyond the limits."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from companion import metrics


class _Reader:
    """What ``metrics._violations`` reads of a TopicCache: ``info.topic_types`` and
    ``json_messages(topic)``."""

    def __init__(self, topics: dict[str, list]):
        self._topics = topics
        self.info = type("Info", (), {"topic_types": {t: "json" for t in topics}})()

    def json_messages(self, topic: str):
        return iter(self._topics[topic])


def _samples(seed: int = 3, n: int = 400):
    rng = np.random.default_rng(seed)
    euler = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-0.6, 0.6, n),
                             rng.uniform(-math.pi, math.pi, n)])       # roll, pitch, yaw
    rot = Rotation.from_euler("ZYX", euler[:, ::-1])                   # yaw, pitch, roll
    xyzw = rot.as_quat()
    v_ned = rng.normal([15.0, 5.0, 0.0], [8.0, 8.0, 4.0], (n, 3))
    truth = [(1_000 * (k + 1), {"q": [float(q[3]), float(q[0]), float(q[1]), float(q[2])],
                                "v_ned_mps": v.tolist()})
             for k, (q, v) in enumerate(zip(xyzw, v_ned))]
    wind = [(1_000 * (k * 7 + 3), {"wind_ned_mps": rng.normal(0.0, 6.0, 3).tolist()})
            for k in range(n // 7)]
    controls = rng.uniform(-1.3, 1.3, (n, 16))
    controls[:, 3] = rng.uniform(-0.2, 1.2, n)
    sent = [(1_000 * k, {"controls": c.tolist()}) for k, c in enumerate(controls)]
    sent[5][1]["controls"][1] = None              # a NaN sent (null in JSON) is a violation
    return truth, wind, sent, rot


def _reference(truth, wind, sent, rot) -> dict[str, int]:
    counts = dict.fromkeys(("alpha", "sideslip", "bank", "pitch", "actuators"), 0)
    wtimes = [t for t, _ in wind]
    for k, (t, st) in enumerate(truth):
        i = np.searchsorted(wtimes, t, side="right") - 1
        w = np.asarray(wind[i][1]["wind_ned_mps"]) if i >= 0 else np.zeros(3)
        u, v, wb = rot[k].inv().apply(np.asarray(st["v_ned_mps"]) - w)
        alpha = math.atan2(wb, u)
        beta = math.asin(v / max(math.sqrt(u * u + v * v + wb * wb), 1e-3))
        yaw, pitch, roll = rot[k].as_euler("ZYX")
        counts["alpha"] += not -0.1 <= alpha <= 0.3
        counts["sideslip"] += abs(beta) > 0.2
        counts["bank"] += abs(roll) > math.radians(35.0)
        counts["pitch"] += abs(pitch) > math.radians(20.0)
    for _, c in sent:
        x = c["controls"]
        counts["actuators"] += any(a is None or abs(a) > 1.0 for a in x[:3]) or \
            x[3] is None or not 0.0 <= x[3] <= 1.0
    return counts


def test_violation_counts_match_a_per_sample_reference():
    truth, wind, sent, rot = _samples()
    reader = _Reader({"/truth/wind": wind, "/mavlink/out/HIL_ACTUATOR_CONTROLS": sent})
    got = metrics._violations(reader, truth)
    want = _reference(truth, wind, sent, rot)
    assert got == want
    # the draw exercises every limit, on both sides
    assert all(0 < want[k] < len(truth) for k in ("alpha", "sideslip", "bank", "pitch"))
    assert 0 < want["actuators"] < len(sent)


def test_no_truth_wind_means_still_air_and_no_samples_no_counts():
    truth, _, sent, rot = _samples(seed=4, n=50)
    reader = _Reader({"/truth/wind": [], "/mavlink/out/HIL_ACTUATOR_CONTROLS": sent})
    assert metrics._violations(reader, truth) == _reference(truth, [], sent, rot)
    empty = _Reader({"/truth/wind": [], "/mavlink/out/HIL_ACTUATOR_CONTROLS": []})
    assert metrics._violations(empty, []) == dict.fromkeys(
        ("alpha", "sideslip", "bank", "pitch", "actuators"), 0)


# -- the wind error against the mean and the total wind ------------------------------------------

def _wind_log(seed: int = 5, seconds: float = 60.0):
    """A synthetic flight's wind topics: truth at 10 Hz (mean: a steady 10 m/s easterly-blowing
    wind plus a 1-cosine gust at 30-35 s; total: mean plus a seeded random-walk "turbulence" of
    about 2 m/s), an estimate at 20 Hz, 5 ms after each truth-rate tick, that follows the mean
    within 0.1 m/s noise, is 50 m/s off in the first 20 s (must be skipped) and has one None
    (the estimator waiting; skipped); setpoints from t = 0.5 s."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 10)
    t_truth = [int(k * 1e8) + 500_000_000 for k in range(n)]
    gust = np.array([0.5 * (1 - math.cos(2 * math.pi * (t * 1e-9 - 30.0) / 5.0))
                     if 30.0 <= t * 1e-9 <= 35.0 else 0.0 for t in t_truth])
    mean = np.column_stack([-3.0 * gust, np.full(n, 10.0), np.zeros(n)])
    turb = np.cumsum(rng.normal(0.0, 0.3, (n, 3)), axis=0)
    turb -= turb.mean(axis=0)
    total = mean + turb
    t_est = [t + d for t in t_truth for d in (5_000_000, 55_000_000)]
    i_est = np.searchsorted(t_truth, t_est, side="right") - 1
    est = mean[i_est] + rng.normal(0.0, 0.1, (len(t_est), 3))
    est[np.array(t_est) < 20.5e9] += 50.0
    est_records = [(t, {"wind_ned_mps": w.tolist()}) for t, w in zip(t_est, est)]
    est_records[800] = (est_records[800][0], {"wind_ned_mps": [None, None, None]})
    topics = {"/estimator/wind": est_records,
              "/truth/wind": [(t, {"wind_ned_mps": w.tolist()}) for t, w in zip(t_truth, total)],
              "/truth/wind_mean": [(t, {"wind_ned_mps": w.tolist()}) for t, w in zip(t_truth, mean)],
              "/guidance/setpoint": [(500_000_000, {})]}
    return topics, t_est, est, mean, total


def _rms_against(t_est, est, t_truth, truth, t0) -> float:
    """Independent reference: every estimate at or after t0 with a value, against the truth
    sample at the same or the last earlier time (numpy searchsorted), horizontal RMS."""
    t_est = np.asarray(t_est)
    keep = (t_est >= t0) & ~np.isnan(est[:, 0])
    i = np.searchsorted(t_truth, t_est[keep], side="right") - 1
    d = est[keep, :2] - truth[i, :2]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def test_wind_error_is_against_the_total_wind_and_the_mean_wind_is_its_own_key():
    topics, t_est, est, mean, total = _wind_log()
    est = est.copy()
    est[800] = np.nan
    t_truth = np.array([t for t, _ in topics["/truth/wind"]])
    t0 = 500_000_000 + 20_000_000_000
    s = metrics.flight_metrics("synthetic.mcap", 0, reader=_Reader(topics))
    want_mean = _rms_against(t_est, est, t_truth, mean, t0)
    want_total = _rms_against(t_est, est, t_truth, total, t0)
    assert s["wind_rms_error_mps"] == pytest.approx(want_total, rel=1e-12)
    assert s["wind_rms_error_mean_mps"] == pytest.approx(want_mean, rel=1e-12)
    # the estimate follows the mean: about sqrt(2) 0.1 m/s against it, the turbulence against
    # the total (the skipped first 20 s would add 70 m/s)
    assert 0.1 < s["wind_rms_error_mean_mps"] < 0.2
    assert s["wind_rms_error_mps"] > 1.0
    assert set(metrics.SUMMARY_KEYS) <= set(s)
    assert "wind_rms_error_mean_mps" in metrics.summary_table(s)
    # the replay's max error comes with the same errors; the fly summary has no such key
    assert "wind_max_error_mps" not in s
    with_max = metrics.flight_metrics("synthetic.mcap", 0, reader=_Reader(topics), wind_max=True)
    keep = (np.asarray(t_est) >= t0) & ~np.isnan(est[:, 0])
    i = np.searchsorted(t_truth, np.asarray(t_est)[keep], side="right") - 1
    want_max = float(np.max(np.hypot(*(est[keep, :2] - total[i, :2]).T)))
    assert with_max["wind_max_error_mps"] == pytest.approx(want_max, rel=1e-12)
    assert with_max == {**s, "wind_max_error_mps": with_max["wind_max_error_mps"]}


def test_the_slow_wind_error_is_against_the_low_passed_total_wind():
    """``wind_rms_error_slow_mps``: against the total wind through a first-order low-pass of
    20 s (scipy's lfilter on the truth's even samples as the reference, rel 1e-9): the estimate
    follows the mean wind, and the synthetic turbulence (a random walk about it) is partly
    slower than 20 s, so the figure lies between the mean-wind and the total-wind errors."""
    from scipy.signal import lfilter
    topics, t_est, est, mean, total = _wind_log(seed=8)
    est = est.copy()
    est[800] = np.nan
    t_truth = np.array([t for t, _ in topics["/truth/wind"]])
    dt = float(np.diff(t_truth)[0]) * 1e-9
    assert np.all(np.diff(t_truth) == np.diff(t_truth)[0])
    a = dt / (metrics.SLOW_WIND_TAU_S + dt)
    low = lfilter([a], [1.0, a - 1.0], total - total[0], axis=0) + total[0]
    s = metrics.flight_metrics("synthetic.mcap", 0, reader=_Reader(topics))
    want = _rms_against(t_est, est, t_truth, low, 500_000_000 + 20_000_000_000)
    assert s["wind_rms_error_slow_mps"] == pytest.approx(want, rel=1e-9)
    assert s["wind_rms_error_mean_mps"] < s["wind_rms_error_slow_mps"] < s["wind_rms_error_mps"]
    assert "wind_rms_error_slow_mps" in metrics.summary_table(s)
    assert metrics.empty_summary(7, None)["wind_rms_error_slow_mps"] is None


def test_a_log_without_the_mean_wind_has_no_mean_wind_error():
    topics, t_est, est, _, total = _wind_log(seed=6)
    del topics["/truth/wind_mean"]
    est = est.copy()
    est[800] = np.nan
    t_truth = np.array([t for t, _ in topics["/truth/wind"]])
    s = metrics.flight_metrics("old.mcap", 0, reader=_Reader(topics))
    want = _rms_against(t_est, est, t_truth, total, 500_000_000 + 20_000_000_000)
    assert s["wind_rms_error_mps"] == pytest.approx(want, rel=1e-12)
    assert s["wind_rms_error_mean_mps"] is None
    assert metrics.empty_summary(7, None)["wind_rms_error_mean_mps"] is None


def test_mpc_counts_count_each_axis_record_by_its_flags():
    """``mpc_steps`` / ``mpc_fallbacks`` / ``mpc_clipped`` count the axis records of the MPC
    (explicit or online), ``mpc_infeasible`` every record flagged infeasible; a record without
    ``clipped`` (a log from before it) counts as not clipped."""
    rng = np.random.default_rng(3)
    recs, want = [], {"steps": 0, "fallbacks": 0, "clipped": 0, "infeasible": 0}
    for k in range(400):
        source = rng.choice(["explicit", "online", "pid"], p=[0.8, 0.15, 0.05])
        clipped, infeasible = bool(rng.random() < 0.1), bool(rng.random() < 0.05)
        rec = {"controller": "mpc_lon" if k % 2 else "mpc_lat", "source": str(source),
               "infeasible": infeasible}
        if k % 7:
            rec["clipped"] = clipped
        recs.append((k, rec))
        mpc = source != "pid"
        want["steps"] += mpc
        want["fallbacks"] += source == "online"
        want["clipped"] += mpc and clipped and bool(k % 7)
        want["infeasible"] += infeasible
    got = metrics._mpc_counts(_Reader({"/mpc/output": recs}))
    assert (got["mpc_steps"], got["mpc_fallbacks"], got["mpc_clipped"], got["mpc_infeasible"]) \
        == (want["steps"], want["fallbacks"], want["clipped"], want["infeasible"])
    assert want["clipped"] > 10 and want["fallbacks"] > 10


# -- the truth in body axes, shared by the violations and the report's wind figure ---------------

def test_one_rotation_for_both_sides():
    """The bridge's magnetometer and the companion's metrics use contract.rotation's matrix,
    which is scipy's body-to-NED matrix of the same quaternion (to 1e-12), one sample or n at
    once (the magnetometer's use: tests/test_bridge_sensors.py)."""
    from contract.rotation import quat_to_dcm
    truth, _, _, rot = _samples(seed=6, n=50)
    q = np.array([st["q"] for _, st in truth])
    np.testing.assert_allclose(np.moveaxis(quat_to_dcm(q.T), 2, 0), rot.as_matrix(), atol=1e-12)
    np.testing.assert_array_equal(quat_to_dcm(q[7]), quat_to_dcm(q.T)[:, :, 7])


def test_the_reports_wind_in_body_axes_is_the_latest_wind_rotated_per_sample():
    """companion.report.wind_body (vectorised, shared with metrics._air_angles) against the
    per-sample loop it replaced: R(q)' times the latest truth wind at or before the sample, the
    first wind before it (the first two truth samples here come before the first wind). Equal
    to 1e-13 m/s (the two sum the three products in different orders: measured 3.6e-15 on
    winds of up to 27 m/s), and to scipy's inverse rotation to 1e-12 m/s."""
    from types import SimpleNamespace as NS

    from contract.rotation import quat_to_dcm
    from companion.report import wind_body
    truth, wind, _, rot = _samples(seed=7, n=400)
    assert truth[0][0] < wind[0][0]
    wtimes = [t for t, _ in wind]
    latest = [np.asarray(wind[max(np.searchsorted(wtimes, t, side="right") - 1, 0)][1]
                         ["wind_ned_mps"]) for t, _ in truth]
    loop = np.array([quat_to_dcm(st["q"]).T @ w for (_, st), w in zip(truth, latest)])
    got = wind_body(NS(truth=truth, truth_wind=wind))
    assert got.shape == (3, len(truth))
    np.testing.assert_allclose(got.T, loop, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got.T, rot.inv().apply(np.array(latest)), rtol=0, atol=1e-12)
