"""The summary's constraint-violation counts (companion/metrics.py) against an independent
per-sample computation (scipy's Rotation for the body axes and the Euler angles), on seeded
random truth samples many of which lie beyond the limits."""
from __future__ import annotations

import math

import numpy as np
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
