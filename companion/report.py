"""``mpflight report LOG.mcap [-o DIR]``: figures of a flight log in the thesis's style, and a summary.

Examples::

    mpflight report logs/run.mcap                 # -> logs/run-report/*.png, summary.md
    mpflight report logs/run.mcap -o out/report

Figures (PNG, matplotlib's non-interactive Agg backend; simulation time in s on the x axes):

- ``path.png``: horizontal path, true track and the planned path, waypoints numbered, the mean
  true wind as an arrow (thesis fig. 11.13);
- ``setpoints.png``: airspeed, altitude, bank and course setpoints against the true values
  (fig. 11.15);
- ``controls.png``: the four normalised actuator commands sent to the bridge (fig. 11.16);
- ``wind_body.png``: the true wind in body axes (u_w, v_w, w_w) (fig. 11.14);
- ``wind_estimate.png``: the wind estimate, north/east/down, with its +-2 sigma band, against
  the true mean wind (steady + gusts) and the true total wind (turbulence included; figs.
  12.5-12.12);
- ``mpc_regions.png``: the critical-region id of each MPC axis, fallback steps marked;
- ``solve_times.png``: MPC and estimator solve times (wall clock, ms, log scale);

plus ``summary.md``: the ``mpflight fly`` summary table (``companion.metrics``), what the log
holds (and, for a damaged log, how much was recovered) and the figure list.
Works on damaged logs: what ``companion.logread`` recovered is plotted.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

#: the topics the figures read (docs/topics.md)
TOPICS = ("/guidance/setpoint", "/truth/state", "/truth/wind", "/truth/wind_mean",
          "/estimator/wind", "/mpc/output", "/mission/state", "/mission/waypoints",
          "/mavlink/out/HIL_ACTUATOR_CONTROLS")
FIGURES = ("path", "setpoints", "controls", "wind_body", "wind_estimate", "mpc_regions",
           "solve_times")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG.mcap", help="the flight log (a damaged one too)")
    parser.add_argument("-o", "--output", default=None, metavar="DIR",
                        help="directory for the PNGs and summary.md (default LOG-report/ next to the log)")


# -- reading the log into arrays ------------------------------------------------------------
class LogData:
    """The topics the figures need, as (times in s, payloads) lists; NED metres about home."""

    def __init__(self, path: str) -> None:
        from companion.flight.geo import LocalFrame
        from companion.logread import TopicCache, open_log
        from companion.metrics import METRIC_TOPICS

        self.reader = TopicCache(open_log(path), set(TOPICS) | set(METRIC_TOPICS))
        self.info = self.reader.info
        get = self._topic
        self.setpoints = get("/guidance/setpoint")
        self.truth = get("/truth/state")
        self.truth_wind = get("/truth/wind")
        self.truth_wind_mean = get("/truth/wind_mean")
        self.wind = get("/estimator/wind")
        self.mpc = get("/mpc/output")
        self.missions = get("/mission/state")
        self.waypoints = get("/mission/waypoints")
        self.actuators = get("/mavlink/out/HIL_ACTUATOR_CONTROLS")
        home = next((m["home"] for _, m in reversed(self.missions) if m.get("home")), None)
        if home is None and self.truth:
            st = self.truth[0][1]
            home = [st["lat_deg"], st["lon_deg"], st["alt_m"]]
        self.frame = LocalFrame(*home) if home else None

    def _topic(self, topic: str) -> list[tuple[float, Any]]:
        return [(t * 1e-9, m) for t, m in self.reader.json_messages(topic)]


def _euler(q: list[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of a body-to-NED unit quaternion [w, x, y, z] (3-2-1 Euler)."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _wrap_deg(a):
    """Radians -> degrees in [-180, 180), with a gap (NaN) where the angle wraps."""
    import numpy as np
    d = (np.degrees(np.asarray(a, dtype=float)) + 180.0) % 360.0 - 180.0
    d[1:][np.abs(np.diff(d)) > 180.0] = np.nan
    return d


# -- the figures ----------------------------------------------------------------------------
def _no_data(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} in this log", ha="center", va="center", transform=ax.transAxes)


def _style(ax, ylabel: str, legend_loc: str = "upper right", **legend: Any) -> None:
    """The look every panel shares: y label, light grid, small legend."""
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc=legend_loc, fontsize=8, **legend)


def _finish(fig, axes, title: str):
    """Time axis label on the bottom panel, title on the top one."""
    axes[-1].set_xlabel("simulation time (s)")
    axes[0].set_title(title)
    return fig


def fig_path(d: LogData, plt):
    """Fig. 11.13: north over east, the true track, the planned path, waypoints and wind."""
    import numpy as np
    fig, ax = plt.subplots(figsize=(7, 7))
    if d.frame is None or not d.truth:
        _no_data(ax, "position")
        return fig
    ne = np.array([d.frame.to_ne(s["lat_deg"], s["lon_deg"]) for _, s in d.truth])
    ax.plot(ne[:, 1], ne[:, 0], "b-", lw=1.2, label="true track")
    if d.setpoints:
        p = np.array([s["path_ne_m"] for _, s in d.setpoints])
        ax.plot(p[:, 1], p[:, 0], "k--", lw=0.9, label="planned path (guidance)")
    if d.waypoints:
        wp = np.array([d.frame.to_ne(w["latitude"], w["longitude"]) for _, w in d.waypoints])
        ax.plot(wp[:, 1], wp[:, 0], "rs", ms=7, label="waypoints")
        for k, (n, e) in enumerate(wp):
            ax.annotate(str(k), (e, n), textcoords="offset points", xytext=(6, 6), color="r")
    ax.plot(ne[0, 1], ne[0, 0], "go", label="start")
    if d.truth_wind:
        w = np.mean([m["wind_ned_mps"] for _, m in d.truth_wind], axis=0)
        speed = math.hypot(w[0], w[1])
        if speed > 0.05:
            span = max(np.ptp(ne[:, 0]), np.ptp(ne[:, 1]), 100.0)
            scale = 0.15 * span / speed
            x0, y0 = ne[:, 1].min(), ne[:, 0].max()
            ax.annotate("", xy=(x0 + w[1] * scale, y0 + w[0] * scale), xytext=(x0, y0),
                        arrowprops=dict(arrowstyle="-|>", color="c", lw=2))
            frm = math.degrees(math.atan2(-w[1], -w[0])) % 360.0
            ax.annotate(f"wind {speed:.1f} m/s from {frm:.0f} deg", (x0, y0), color="c",
                        textcoords="offset points", xytext=(0, -6), va="top")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Horizontal path (cf. thesis fig. 11.13)")
    return fig


def fig_setpoints(d: LogData, plt):
    """Fig. 11.15: references (guidance) against the true airspeed, altitude, bank, course."""
    import numpy as np
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    if not (d.setpoints and d.truth):
        _no_data(axes[0], "setpoints or truth")
        return fig
    ts = np.array([t for t, _ in d.setpoints])
    tt = np.array([t for t, _ in d.truth])
    sp = {k: np.array([s[k] for _, s in d.setpoints], dtype=float)
          for k in ("airspeed_mps", "altitude_m", "roll_rad", "course_rad")}
    eul = np.array([_euler(s["q"]) for _, s in d.truth])
    v = np.array([s["v_ned_mps"] for _, s in d.truth])
    rows = [("airspeed (m/s)", sp["airspeed_mps"], [s["airspeed_mps"] for _, s in d.truth]),
            ("altitude (m AMSL)", sp["altitude_m"], [s["alt_m"] for _, s in d.truth]),
            ("bank angle (deg)", np.degrees(sp["roll_rad"]), np.degrees(eul[:, 0])),
            ("course (deg)", _wrap_deg(sp["course_rad"]), _wrap_deg(np.arctan2(v[:, 1], v[:, 0])))]
    for ax, (label, ref, actual) in zip(axes, rows):
        ax.plot(tt, actual, "b-", lw=1.0, label="true")
        ax.step(ts, ref, "r--", lw=1.0, where="post", label="setpoint")
        _style(ax, label)
    return _finish(fig, axes, "Setpoints vs actual values (cf. thesis fig. 11.15)")


def fig_controls(d: LogData, plt):
    """Fig. 11.16: the normalised actuator commands (contract channel order)."""
    import numpy as np
    from contract.mavlink import CH_AILERON, CH_ELEVATOR, CH_RUDDER, CH_THROTTLE
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    if not d.actuators:
        _no_data(axes[0], "actuator commands")
        return fig
    t = np.array([m["time_usec"] * 1e-6 for _, m in d.actuators])
    c = np.array([[x if x is not None else np.nan for x in m["controls"][:4]]
                  for _, m in d.actuators])
    for ax, (ch, label) in zip(axes, ((CH_ELEVATOR, "elevator"), (CH_AILERON, "aileron"),
                                      (CH_RUDDER, "rudder"), (CH_THROTTLE, "throttle"))):
        ax.plot(t, c[:, ch], "b-", lw=0.8, label=label)
        ax.set_ylim(-1.05 if ch != CH_THROTTLE else -0.05, 1.05)
        _style(ax, f"{label} (normalised)", "lower right" if ch == CH_THROTTLE else "upper right")
    return _finish(fig, axes, "Control actions sent to the aircraft (cf. thesis fig. 11.16)")


def wind_body(d: LogData):
    """(3, n) the true wind in body axes at each truth sample, m/s: the latest ``/truth/wind``
    (the first before it) rotated by the true attitude (``companion.metrics.into_body``)."""
    from companion.metrics import into_body, latest_wind
    return into_body(d.truth, latest_wind(d.truth, d.truth_wind, hold_first=True))[1]


def fig_wind_body(d: LogData, plt):
    """Fig. 11.14: the true wind rotated into body axes with the true attitude."""
    import numpy as np
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if not (d.truth and d.truth_wind):
        _no_data(ax, "truth wind")
        return fig
    body = wind_body(d)
    tt = np.array([t for t, _ in d.truth])
    for k, (label, style) in enumerate((("u_w (forward)", "b-"), ("v_w (right)", "r-"),
                                        ("w_w (down)", "g-"))):
        ax.plot(tt, body[k], style, lw=1.0, label=label)
    _style(ax, "wind in body axes (m/s)")
    return _finish(fig, [ax], "True wind in body axes (cf. thesis fig. 11.14)")


def fig_wind_estimate(d: LogData, plt):
    """Figs. 12.5-12.12: wind estimate (+-2 sigma) against truth, per NED component."""
    import numpy as np
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    if not d.wind:
        _no_data(axes[0], "wind estimate")
        return fig
    te = np.array([t for t, _ in d.wind])
    w = np.array([[x if x is not None else np.nan for x in m["wind_ned_mps"]] for _, m in d.wind])
    var = np.array([[(m["covariance"][k][k] if m.get("covariance") and m["covariance"][k][k]
                      is not None else np.nan) for k in range(3)] for _, m in d.wind])
    sigma = np.sqrt(np.clip(var, 0.0, None))
    name = d.wind[-1][1].get("estimator", "?")
    # the total wind thin and grey under the mean wind (a log from before it: "truth" alone)
    truths = [(np.array([t for t, _ in series]), np.array([m["wind_ned_mps"] for _, m in series]),
               style)
              for series, style in (
                  (d.truth_wind, {"color": "0.55", "ls": "-", "lw": 0.6,
                                  "label": "truth, total" if d.truth_wind_mean else "truth"}),
                  (d.truth_wind_mean, {"color": "k", "ls": "--", "lw": 1.0,
                                       "label": "truth, mean (steady + gusts)"})) if series]
    for k, (ax, comp) in enumerate(zip(axes, ("north", "east", "down"))):
        ax.fill_between(te, w[:, k] - 2 * sigma[:, k], w[:, k] + 2 * sigma[:, k], color="r",
                        alpha=0.15, label="estimate +-2 sigma")
        ax.plot(te, w[:, k], "r-", lw=1.0, label=f"estimate ({name})")
        for tt, truth, style in truths:
            ax.plot(tt, truth[:, k], **style)
        _style(ax, f"wind {comp} (m/s)")
    return _finish(fig, axes, "Wind estimate vs truth, NED, blowing towards (cf. thesis figs. 12.5-12.12)")


def _mpc_series(d: LogData) -> dict[str, tuple[list, list, list, list]]:
    """controller -> (times s, regions, fallback flags, solve times ms)."""
    from companion.metrics import FALLBACK_SOURCES
    out: dict[str, tuple[list, list, list, list]] = {}
    for t, r in d.mpc:
        s = out.setdefault(r.get("controller", "?"), ([], [], [], []))
        s[0].append(t)
        s[1].append(r.get("region", -1) if r.get("region") is not None else -1)
        s[2].append(r.get("source") in FALLBACK_SOURCES or bool(r.get("infeasible")))
        s[3].append((r.get("solve_time_s") or math.nan) * 1e3)
    return out


def fig_mpc_regions(d: LogData, plt):
    """The critical region each explicit-MPC axis was in; fallback/infeasible steps marked."""
    import numpy as np
    from matplotlib.ticker import MaxNLocator
    series = _mpc_series(d)
    fig, axes = plt.subplots(max(len(series), 1), 1, figsize=(9, 3 * max(len(series), 1)),
                             sharex=True, squeeze=False)
    axes = axes[:, 0]
    if not series:
        _no_data(axes[0], "MPC output")
        return fig
    for ax, (name, (t, reg, fb, _)) in zip(axes, sorted(series.items())):
        t, reg, fb = np.array(t), np.array(reg), np.array(fb, dtype=bool)
        ax.step(t, reg, "b-", lw=0.8, where="post", label="region id")
        ax.plot(t[fb], reg[fb], "rx", ms=6, label=f"fallback / infeasible ({int(fb.sum())})")
        ax.set_ylim(reg.min() - 0.5, reg.max() + 0.5)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        _style(ax, f"{name} region id")
    return _finish(fig, axes, "Explicit MPC: critical region and fallbacks")


def fig_solve_times(d: LogData, plt):
    """Wall-clock solve times of each MPC axis and of the wind estimator (ms, log scale)."""
    import numpy as np
    fig, ax = plt.subplots(figsize=(9, 4.5))
    series = _mpc_series(d)
    plotted = False
    for name, (t, _, _, ms) in sorted(series.items()):
        ax.plot(t, ms, ".", ms=2, label=f"{name} (median {np.nanmedian(ms):.3f} ms)")
        plotted = True
    est = [(t, m["solve_time_s"] * 1e3) for t, m in d.wind if m.get("solve_time_s")]
    if est:
        te, ms = zip(*est)
        ax.plot(te, ms, ".", ms=2, label=f"wind estimator (median {np.median(ms):.3f} ms)")
        plotted = True
    if not plotted:
        _no_data(ax, "solve times")
        return fig
    ax.set_yscale("log")
    _style(ax, "solve time (ms, wall clock)", markerscale=4)
    return _finish(fig, [ax], "Solve times per control step")


FIGURE_FUNCTIONS = {"path": fig_path, "setpoints": fig_setpoints, "controls": fig_controls,
                    "wind_body": fig_wind_body, "wind_estimate": fig_wind_estimate,
                    "mpc_regions": fig_mpc_regions, "solve_times": fig_solve_times}


# -- the report -----------------------------------------------------------------------------
def summary_markdown(d: LogData, path: str, summary: dict[str, Any], figures: list[str]) -> str:
    """The one-page summary: the fly summary table, the log, the figures."""
    from companion.metrics import summary_table
    info = d.info
    run = dict(d.reader.metadata()).get("run", {})
    lines = [f"# Flight report: {Path(path).name}", ""]
    lines.append("Run: " + ", ".join(f"{k}={v}" for k, v in run.items() if v) if run else "Run: n/a")
    lines.append("")
    if info.damaged:
        lines.append(f"**Damaged log**: recovered {info.message_count} messages "
                     f"({info.bytes_used} of {info.file_size} bytes, {info.chunk_count} chunks); "
                     f"stopped at: {info.damage}.")
    else:
        lines.append(f"Log: {info.message_count} messages, {info.duration_s:.1f} s simulated.")
    lines += ["", "## Summary (as `mpflight fly` prints it)", "", "```",
              summary_table(summary), "```", "", "## Figures", ""]
    lines += [f"![{name}]({name}.png)" for name in figures]
    return "\n".join(lines) + "\n"


def make_report(path: str, out_dir: str | None = None) -> tuple[Path, list[Path]]:
    """Write every figure and summary.md; returns (directory, the PNG paths)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from companion.metrics import flight_metrics

    d = LogData(path)
    out = Path(out_dir) if out_dir else Path(path).with_name(Path(path).stem + "-report")
    out.mkdir(parents=True, exist_ok=True)
    pngs = []
    for name in FIGURES:
        fig = FIGURE_FUNCTIONS[name](d, plt)
        fig.tight_layout()
        png = out / f"{name}.png"
        fig.savefig(png, dpi=90)
        plt.close(fig)
        pngs.append(png)
    total = d.missions[-1][1].get("count", 0) if d.missions else 0
    summary = flight_metrics(path, total, reader=d.reader)
    summary["wall_seconds"] = summary["realtime_factor"] = None   # not in the log
    (out / "summary.md").write_text(summary_markdown(d, path, summary, list(FIGURES)))
    return out, pngs


def run(args: argparse.Namespace) -> int:
    from companion.logread import LogReadError
    try:
        out, pngs = make_report(args.log, args.output)
    except (LogReadError, OSError) as exc:
        print(f"mpflight report: {exc}", file=sys.stderr)
        return 2
    print(f"mpflight report: {len(pngs)} figures and summary.md in {out}")
    return 0
