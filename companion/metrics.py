"""Flight metrics from a run's MCAP log: truth against the companion's references.

Computed from the log only (so ``mpflight report`` can reuse them on any log):

- cross-track: the true position (``/truth/state``) against the path the companion was following:
  for each truth sample the latest ``/guidance/setpoint`` gives the path point at the guidance's
  progress and the path's tangent heading there; the signed distance from that tangent line
  (+ right) is the cross-track error. "Straight" samples are those whose path curvature is 0.
  Only samples while a mission leg is flown count (mode AUTO, leg kind waypoint/loiter/rtl,
  not the hold circle after the mission).
- altitude: true altitude minus the guidance's altitude reference; airspeed: true airspeed
  minus the airspeed reference (same samples).
- wind: horizontal |estimate - truth| RMS of the ``/estimator/wind`` samples after the first
  ``wind_skip_s`` = 20 s of the flight (sim time from the first controlled frame), each against
  the latest truth sample at or before it. ``wind_rms_error_mps`` is against the wind at the
  aircraft (``/truth/wind``, Dryden turbulence included); ``wind_rms_error_mean_mps`` against
  the MEAN wind (``/truth/wind_mean``: steady wind plus the scenario's gusts, no turbulence;
  None for a log from before it existed). Without turbulence the two agree. In turbulence the
  estimator also follows the turbulence slower than itself, which counts as error against the
  mean wind, and the faster part counts against the total (``docs/companion.md``, "The wind
  error"); ``wind_rms_error_slow_mps`` is against the total wind low-passed (first order,
  ``SLOW_WIND_TAU_S`` = 20 s): the part of the wind an estimator can follow.
- MPC: counts of ``/mpc/output`` records of the MPC axes (one per axis per step), fallbacks
  (source "online"/"fallback": the piqp twin decided) and infeasible steps.
- constraint violations: truth samples beyond each limit: angle of attack outside the linear
  model's validity [-0.1, 0.3] rad, sideslip beyond 0.2 rad, bank beyond the bank limit plus
  5 deg, pitch beyond the pitch limit plus 5 deg (the soft limits; 5 deg is the tolerance
  granted to a soft limit), and actuator commands outside [-1, 1] / [0, 1] (hard).

Units SI; every number in the summary is a float, int or None (None: not available in the log).
"""
from __future__ import annotations

import bisect
import math
from typing import Any

import numpy as np

from contract.rotation import quat_to_dcm

ALPHA_RANGE = (-0.1, 0.3)
BETA_MAX = 0.2
BANK_LIMIT = math.radians(30.0)
PITCH_LIMIT = math.radians(15.0)
SOFT_TOLERANCE = math.radians(5.0)
FLOWN_LEGS = ("waypoint", "loiter", "rtl")
#: /mpc/output ``source`` values of a step the online twin decided
FALLBACK_SOURCES = ("fallback", "online")

SUMMARY_KEYS = ("completed", "waypoints_total", "waypoints_reached", "sim_seconds",
                "wall_seconds", "realtime_factor", "cross_track_rms_m", "cross_track_max_m",
                "altitude_rms_m", "airspeed_rms_mps", "wind_rms_error_mps",
                "wind_rms_error_mean_mps", "mpc_steps", "mpc_fallbacks", "mpc_infeasible",
                "constraint_violations", "log")
#: the truth wind topics: total (turbulence included) and mean (steady + gusts)
TRUTH_WIND, TRUTH_WIND_MEAN = "/truth/wind", "/truth/wind_mean"
#: time constant (s) of the low-pass of the total wind ``wind_rms_error_slow_mps`` is against
SLOW_WIND_TAU_S = 20.0


def _rms(x: list[float]) -> float | None:
    return float(math.sqrt(np.mean(np.square(x)))) if x else None


def _latest(times: list[int], t: int) -> int:
    """Index of the last time <= t (-1 if none)."""
    return bisect.bisect_right(times, t) - 1


def _read(reader, topic: str) -> list[tuple[int, Any]]:
    if topic not in reader.info.topic_types:
        return []
    return list(reader.json_messages(topic))


def empty_summary(total: int, log: str | None) -> dict[str, Any]:
    return {"completed": False, "waypoints_total": total, "waypoints_reached": 0,
            "sim_seconds": 0.0, "wall_seconds": 0.0, "realtime_factor": 0.0,
            "cross_track_rms_m": None, "cross_track_max_m": None, "altitude_rms_m": None,
            "airspeed_rms_mps": None, "wind_rms_error_mps": None,
            "wind_rms_error_mean_mps": None, "wind_rms_error_slow_mps": None, "mpc_steps": 0,
            "mpc_fallbacks": 0, "mpc_infeasible": 0, "mpc_clipped": 0,
            "constraint_violations": {"alpha": 0, "sideslip": 0, "bank": 0, "pitch": 0,
                                      "actuators": 0}, "log": log}


#: the topics the metrics read
METRIC_TOPICS = ("/guidance/setpoint", "/mission/state", "/truth/state", TRUTH_WIND,
                 TRUTH_WIND_MEAN, "/estimator/wind", "/mpc/output",
                 "/mavlink/out/HIL_ACTUATOR_CONTROLS")


def flight_metrics(path: str | None, waypoints_total: int, wind_skip_s: float = 20.0,
                   reader=None, wind_max: bool = False) -> dict[str, Any]:
    """The summary dictionary (``SUMMARY_KEYS`` plus details) of the log at ``path``.
    ``reader``: a ``companion.logread.TopicCache`` of ``METRIC_TOPICS`` already read;
    ``wind_max``: also ``wind_max_error_mps``, the largest of the errors whose RMS is
    ``wind_rms_error_mps`` (None without any; ``mpflight replay``'s comparison)."""
    from companion.logread import TopicCache, open_log

    out = empty_summary(waypoints_total, path)
    if path is None:
        return out
    if reader is None:
        reader = TopicCache(open_log(path), METRIC_TOPICS)
    setpoints = _read(reader, "/guidance/setpoint")
    missions = _read(reader, "/mission/state")
    truth = _read(reader, "/truth/state")
    if missions:
        last = missions[-1][1]
        reached = set(last.get("reached_items", []))
        out["waypoints_reached"] = len(reached)
        out["completed"] = bool(last.get("completed")) and len(reached) >= waypoints_total
        out["home"] = last.get("home")
    if setpoints:
        out["sim_seconds"] = (setpoints[-1][0] - setpoints[0][0]) * 1e-9
    out.update(_tracking(setpoints, missions, truth))
    errs = wind_errors(reader, setpoints, wind_skip_s)
    out["wind_rms_error_mps"] = _rms(errs)
    if wind_max:
        out["wind_max_error_mps"] = max(errs) if errs else None
    out["wind_rms_error_mean_mps"] = _rms(wind_errors(reader, setpoints, wind_skip_s,
                                                      truth_topic=TRUTH_WIND_MEAN))
    out["wind_rms_error_slow_mps"] = _rms(wind_errors(
        reader, setpoints, wind_skip_s, truth=low_passed(_read(reader, TRUTH_WIND),
                                                         SLOW_WIND_TAU_S)))
    out.update(_mpc_counts(reader))
    out["constraint_violations"] = _violations(reader, truth)
    return out


def _mode_at(missions: list, t: int) -> str:
    times = [m[0] for m in missions]
    i = _latest(times, t)
    return missions[i][1].get("mode", "") if i >= 0 else ""


def _tracking(setpoints: list, missions: list, truth: list) -> dict[str, Any]:
    from companion.flight.geo import LocalFrame

    home = missions[-1][1].get("home") if missions else None
    res: dict[str, Any] = {}
    if not (setpoints and truth and home):
        return res
    frame = LocalFrame(*home)
    sp_times = [s[0] for s in setpoints]
    mode_times = [m[0] for m in missions]
    xt, xt_straight, alt, aspd = [], [], [], []
    for t, st in truth:
        i = _latest(sp_times, t)
        j = _latest(mode_times, t)
        if i < 0 or j < 0 or missions[j][1].get("mode") != "AUTO":
            continue
        sp = setpoints[i][1]
        if sp.get("leg_kind") not in FLOWN_LEGS or missions[j][1].get("completed"):
            continue
        n, e = frame.to_ne(st["lat_deg"], st["lon_deg"])
        pn, pe = sp["path_ne_m"]
        h = sp["path_heading_rad"]
        err = -(n - pn) * math.sin(h) + (e - pe) * math.cos(h)
        xt.append(err)
        if abs(sp.get("path_curvature") or 0.0) < 1e-9:
            xt_straight.append(err)
        alt.append(st["alt_m"] - sp["altitude_m"])
        aspd.append(st["airspeed_mps"] - sp["airspeed_mps"])
    res["cross_track_rms_m"] = _rms(xt)
    res["cross_track_max_m"] = float(max(abs(x) for x in xt)) if xt else None
    res["cross_track_straight_rms_m"] = _rms(xt_straight)
    res["altitude_rms_m"] = _rms(alt)
    res["altitude_max_m"] = float(max(abs(x) for x in alt)) if alt else None
    res["airspeed_rms_mps"] = _rms(aspd)
    res["tracking_samples"] = len(xt)
    return res


def wind_errors(reader, setpoints: list, skip_s: float = 20.0,
                truth_topic: str = TRUTH_WIND, truth: list | None = None) -> list[float]:
    """Horizontal |estimate - latest truth| (m/s) of every ``/estimator/wind`` sample later than
    ``skip_s`` after the first setpoint, the truth from ``truth_topic`` (default the total
    wind; [] when the log lacks it) or the samples ``truth`` given; estimates before the first
    truth or without a value (None: the estimator waiting) are left out."""
    est = _read(reader, "/estimator/wind")
    truth = _read(reader, truth_topic) if truth is None else truth
    if not (est and truth and setpoints):
        return []
    t0 = setpoints[0][0] + int(skip_s * 1e9)
    times = [t for t, _ in truth]
    errs = []
    for t, w in est:
        i = _latest(times, t)
        if t < t0 or i < 0 or w["wind_ned_mps"][0] is None:
            continue
        tw = truth[i][1]["wind_ned_mps"]
        errs.append(math.hypot(w["wind_ned_mps"][0] - tw[0], w["wind_ned_mps"][1] - tw[1]))
    return errs


def low_passed(wind: list, tau_s: float) -> list:
    """The wind samples ``wind`` ((log time ns, {"wind_ned_mps": [n, e, d]}), in time order)
    through a first-order low-pass of time constant ``tau_s``, y_k = y_(k-1) + a_k (x_k -
    y_(k-1)), a_k = dt_k / (tau_s + dt_k), started at the first sample; the same form."""
    out, y, t_prev = [], None, None
    for t, w in wind:
        x = w["wind_ned_mps"]
        if y is None:
            y = list(x)
        else:
            dt = (t - t_prev) * 1e-9
            a = dt / (tau_s + dt)
            y = [yi + a * (xi - yi) for yi, xi in zip(y, x)]
        t_prev = t
        out.append((t, {"wind_ned_mps": y}))
    return out


def _mpc_counts(reader) -> dict[str, int]:
    recs = _read(reader, "/mpc/output")
    mpc = [r for _, r in recs if r.get("source") in ("explicit",) + FALLBACK_SOURCES]
    return {"mpc_steps": len(mpc),
            "mpc_fallbacks": sum(1 for r in mpc if r.get("source") in FALLBACK_SOURCES),
            "mpc_infeasible": sum(1 for _, r in recs if r.get("infeasible")),
            "mpc_clipped": sum(1 for r in mpc if r.get("clipped")),
            "controller_steps": len(recs),
            "controllers": sorted({r.get("controller", "") for _, r in recs})}


def _violations(reader, truth: list) -> dict[str, int]:
    """Samples beyond each limit (module docstring), over every truth sample at once: the
    relative wind (truth velocity minus the latest truth wind, NED) rotated into body axes by
    the sample's quaternion gives alpha and sideslip; the quaternion's roll and pitch."""
    counts = {"alpha": 0, "sideslip": 0, "bank": 0, "pitch": 0, "actuators": 0}
    if truth:
        alpha, beta, roll, pitch = _air_angles(truth, _read(reader, TRUTH_WIND))
        counts["alpha"] = int(np.count_nonzero(~((ALPHA_RANGE[0] <= alpha)
                                                 & (alpha <= ALPHA_RANGE[1]))))
        counts["sideslip"] = int(np.count_nonzero(np.abs(beta) > BETA_MAX))
        counts["bank"] = int(np.count_nonzero(np.abs(roll) > BANK_LIMIT + SOFT_TOLERANCE))
        counts["pitch"] = int(np.count_nonzero(np.abs(pitch) > PITCH_LIMIT + SOFT_TOLERANCE))
    sent = _read(reader, "/mavlink/out/HIL_ACTUATOR_CONTROLS")
    if sent:    # aileron, elevator, rudder in [-1, 1], throttle in [0, 1]; None (NaN) beyond
        ctl = np.array([c["controls"][:4] for _, c in sent], dtype=float)
        inside = (np.abs(ctl[:, :3]) <= 1.0).all(axis=1) & (0.0 <= ctl[:, 3]) & (ctl[:, 3] <= 1.0)
        counts["actuators"] = int(np.count_nonzero(~inside))
    return counts


def latest_wind(truth: list, wind: list, hold_first: bool = False) -> np.ndarray:
    """(n, 3) NED wind, m/s: for each of the n ``/truth/state`` samples the latest ``/truth/wind``
    sample at or before it; before the first one (or with none) zero, or with ``hold_first``
    the first one (none: zero)."""
    if not wind:
        return np.zeros((len(truth), 3))
    i = np.searchsorted(np.array([t for t, _ in wind]), np.array([t for t, _ in truth]),
                        side="right") - 1
    w = np.array([x["wind_ned_mps"] for _, x in wind], dtype=float)[np.maximum(i, 0)]
    return w if hold_first else np.where((i >= 0)[:, None], w, 0.0)


def into_body(truth: list, vectors_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The truth samples' body-to-NED matrices R (3, 3, n), from their quaternions [w, x, y, z]
    (:func:`contract.rotation.quat_to_dcm` of every sample at once), and R' v of each row v of
    ``vectors_ned`` (n, 3): the vectors in body axes, as (3, n) (x fwd, y right, z down)."""
    q = np.array([st["q"] for _, st in truth], dtype=float)
    R = quat_to_dcm(q.T)
    return R, np.einsum("jin,nj->in", R, vectors_ned)


def _air_angles(truth: list, wind: list) -> tuple[np.ndarray, ...]:
    """(alpha, beta, roll, pitch) in rad of every ``/truth/state`` sample: the relative wind
    (velocity minus :func:`latest_wind`, NED) rotated into body axes (:func:`into_body`)."""
    v = np.array([st["v_ned_mps"] for _, st in truth], dtype=float) - latest_wind(truth, wind)
    R, (u, vb, wb) = into_body(truth, v)
    vt = np.maximum(np.sqrt(u * u + vb * vb + wb * wb), 1e-3)
    alpha = np.arctan2(wb, u)
    beta = np.arcsin(np.clip(vb / vt, -1.0, 1.0))
    roll = np.arctan2(R[2, 1], R[2, 2])
    pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    return alpha, beta, roll, pitch


def summary_table(s: dict[str, Any]) -> str:
    """The summary as a small two-column table."""
    def fmt(v: Any) -> str:
        if v is None:
            return "n/a"
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return f"{v:.3f}"
        if isinstance(v, dict):
            return " ".join(f"{k}={x}" for k, x in v.items())
        return str(v)
    rows = [(k, s.get(k)) for k in SUMMARY_KEYS]
    extra = ("cross_track_straight_rms_m", "altitude_max_m", "wind_rms_error_slow_mps",
             "mpc_clipped", "startup_seconds", "controllers", "end_reason")
    rows += [(k, s[k]) for k in extra if k in s]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {fmt(v)}" for k, v in rows)
