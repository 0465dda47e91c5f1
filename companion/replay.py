"""Replay a flight log through the companion's core: reproduce it, or ask "what if".

The logged inbound frames (``/mavlink/in/raw``, in logged order, which is the core's processing
order) are parsed and handed to a fresh ``companion.core.Core`` built from the log's ``run``
metadata (controller, estimator, home, hold-until-start), exactly as the process would: no
network, no bridge. The core writes a new log of its own. Its outbound frames are compared with
the logged ``/mavlink/out/raw`` frames, byte for byte and in order.

- No changes: every outbound frame must be identical ("replay matches: N messages"); else the
  first differing message is named (index, type, first differing field).
- Changes (``estimator``, ``sets``: parameter values as a GCS would set them before the flight):
  the what-if log is written and the two logs are compared with ``companion.metrics``
  (estimator wind error against the logged truth, setpoint tracking, MPC statistics). This is
  open loop: the aircraft's response (sensors, truth) is the logged one, only the companion's
  decisions change.
- Damaged logs (writer killed, file cut): what ``companion.logread`` recovered is replayed; the
  logged outbound frames then end earlier than the replay's (the last chunk is lost), so only
  the recovered ones are compared and the rest are counted as beyond the recovered log.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

OPEN_LOOP_NOTE = ("open loop: the aircraft's response (sensors, truth) is the logged one; "
                  "only the companion's outputs change")

#: comparison rows: (label, summary key from companion.metrics or this module)
COMPARISON_ROWS = (
    ("wind estimate horizontal RMS error vs truth (m/s)", "wind_rms_error_mps"),
    ("wind estimate horizontal RMS error vs mean wind (m/s)", "wind_rms_error_mean_mps"),
    ("wind estimate horizontal RMS error vs the 20 s low-passed truth (m/s)",
     "wind_rms_error_slow_mps"),
    ("wind estimate max horizontal error vs truth (m/s)", "wind_max_error_mps"),
    ("cross-track RMS, truth vs setpoint path (m)", "cross_track_rms_m"),
    ("cross-track max (m)", "cross_track_max_m"),
    ("altitude RMS vs setpoint (m)", "altitude_rms_m"),
    ("airspeed RMS vs setpoint (m/s)", "airspeed_rms_mps"),
    ("MPC steps", "mpc_steps"),
    ("MPC fallbacks (online twin decided)", "mpc_fallbacks"),
    ("MPC infeasible steps", "mpc_infeasible"),
    ("MPC region changes", "mpc_region_changes"),
    ("MPC solve time mean (ms, wall clock)", "mpc_solve_mean_ms"),
    ("MPC solve time max (ms, wall clock)", "mpc_solve_max_ms"),
)


class ReplayError(Exception):
    """The log cannot be replayed as asked (the message names the log, key or parameter)."""


@dataclass
class Difference:
    """The first outbound message where the replay and the log disagree."""
    index: int
    peer: str | None
    type: str
    field: str | None
    logged: Any
    replayed: Any

    def describe(self) -> str:
        where = f"outbound message {self.index} ({self.type} to {self.peer})"
        if self.field is None:
            return f"{where}: {self.logged} vs {self.replayed}"
        return f"{where}: field {self.field}: logged {self.logged!r}, replayed {self.replayed!r}"


@dataclass
class ReplayResult:
    """What a replay did. ``outbound``: replayed frames; ``logged``: recovered logged frames."""
    log: str
    out_log: str | None
    inbound: int
    outbound: int
    logged: int
    compared: int
    matches: bool
    difference: Difference | None
    damaged: bool
    recovered_messages: int
    bytes_used: int
    file_size: int
    changes: dict[str, Any] = field(default_factory=dict)
    comparison: dict[str, tuple[Any, Any]] = field(default_factory=dict)
    actuator_difference: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["difference"] = None if self.difference is None else dict(self.difference.__dict__)
        d["comparison"] = {k: {"logged": a, "replayed": b} for k, (a, b) in self.comparison.items()}
        return d


# -- building the core ----------------------------------------------------------------------
def run_metadata(reader) -> dict[str, str]:
    """The log's ``run`` metadata record; ReplayError if the log has none."""
    meta = dict(reader.metadata())
    if "run" not in meta:
        raise ReplayError(f"{reader.path}: no 'run' metadata record: not a companion log")
    return meta["run"]


def parse_sets(items: list[str]) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` -> {NAME: value}; ReplayError naming a bad item."""
    from companion.link.params import parse_assignments
    try:
        return parse_assignments(items)
    except ValueError as exc:
        raise ReplayError(str(exc)) from None


def build_core(run: dict[str, str], estimator: str | None, sets: dict[str, float], log: Any,
               stored_params: dict[str, float] | None = None):
    """A core configured as the logged run (``companion.cli.build``; its explicit laws built
    for the ``stored_params`` of the attached store, as the logged companion built them),
    ``estimator`` and ``sets`` applied, writing to ``log``."""
    from companion.cli import build

    for key in ("controller", "estimator", "home", "hold_until_start"):
        if key not in run:
            raise ReplayError(f"run metadata has no {key!r}")
    args = argparse.Namespace(home=run["home"] or None, mission=None,
                              estimator=estimator or run["estimator"],
                              controller=run["controller"], no_log=True, log=None, meta=[],
                              hold_until_start=run["hold_until_start"] == "True",
                              home_item=run.get("home_item") == "True",
                              stored_params=stored_params or {})
    core, _ = build(args)
    for name, value in sets.items():
        if name not in core.registry:
            raise ReplayError(f"--set {name}: no such parameter (known: "
                              + ", ".join(p.name for p in core.registry.params) + ")")
        error = core.registry.set(name, value)
        if error is not None:
            raise ReplayError(f"--set {name}={value:g}: {error}")
    core.log = log
    return core


def attached_state(reader, attachments) -> Any:
    """The stored vehicle state (``companion.store``) a companion attached to its log when it
    started from one (among ``attachments``, the log's), else None. The replay starts from the
    same state, as the determinism rule asks."""
    from companion.store import FILE_NAME, StoreError, parse

    for att in attachments:
        if att.name == FILE_NAME:
            try:
                return parse(att.data, f"{reader.path}:{FILE_NAME}")
            except StoreError as exc:
                raise ReplayError(str(exc)) from None
    return None


def controller_note(reader, core) -> str | None:
    """A note when the controller the replay loaded is not the one the flight logged (another
    build key: the explicit MPC was rebuilt since, so the replay cannot be expected to match)."""
    logged = dict(reader.metadata()).get("controllers", {}).get("key")
    metadata = getattr(core.controller, "metadata", None)
    now = metadata().get("key") if metadata is not None else None
    if logged and now and logged != now:
        return (f"note: the flight used controller build {logged[:12]}, this replay loaded "
                f"{now[:12]} (the autopilot was rebuilt since the flight)")
    return None


def _out_metadata(reader, run: dict[str, str], changes: dict[str, Any]) -> dict[str, str]:
    meta = dict(run)
    meta.update({"program": "mpflight replay", "replay_of": str(reader.path),
                 "replay_changes": ", ".join(f"{k}={v}" for k, v in changes.items()) or "none"})
    if "estimator" in changes:
        meta["estimator"] = changes["estimator"]
    return meta


def _copy_extras(reader, attachments, log) -> None:
    """The logged run's other metadata records and its attachments (the mission file)."""
    for name, data in reader.metadata():
        if name not in ("run", "versions"):
            log.metadata(name, data)
    for att in attachments:
        log.attach(att.name, att.data, att.media_type, att.log_time)


# -- feeding and comparing ------------------------------------------------------------------
#: /companion/event records that are inputs (the process loop's wall-clock observations) -> the
#: core method the process called
WALL_CLOCK_EVENTS = {"bridge_lost": "on_bridge_silence", "bridge_silent": "on_bridge_silence",
                     "bridge_regained": "on_bridge_frames"}


def _inputs(reader):
    """(peer, raw frame) of every logged inbound frame, and (None, event) of every wall-clock
    input event, in log order."""
    topics = ["/mavlink/in/raw"] + (["/companion/event"] if "/companion/event"
                                    in reader.info.topic_types else [])
    if "/mavlink/in/raw" not in reader.info.topic_types:
        return
    for message in reader.messages(topics):
        if message.topic == "/companion/event":
            event = message.json()
            if event.get("event") in WALL_CLOCK_EVENTS:
                yield None, event
        else:
            yield message.peer, message.data


def feed(core, reader) -> tuple[int, list[tuple[str, bytes]]]:
    """Every logged inbound frame through ``core.handle``, and every wall-clock input event
    (a lost bridge) through the core method the process called: (inbound count, outbound)."""
    from companion.link.endpoint import Parser

    parsers = {"bridge": Parser(), "gcs": Parser()}
    out: list[tuple[str, bytes]] = []
    n = 0
    for peer, raw in _inputs(reader):
        if peer is None:
            out.extend(getattr(core, WALL_CLOCK_EVENTS[raw["event"]])(raw["silent_wall_s"]))
            continue
        if peer not in parsers:
            raise ReplayError(f"{reader.path}: inbound frame from unknown peer {peer!r}")
        for received in parsers[peer].parse(raw):
            n += 1
            out.extend(core.handle(received.raw, received.msg, peer))
    return n, out


def _decode(raw: bytes):
    from companion.link.endpoint import Parser
    got = Parser().parse(raw)
    return got[0].msg if got else None


def first_difference(logged: list[tuple[str | None, bytes]],
                     replayed: list[tuple[str, bytes]]) -> Difference | None:
    """The first index where the two frame lists differ (peer, bytes), over the logged length."""
    for i, (a, b) in enumerate(zip(logged, replayed)):
        if a != b:
            return describe_difference(i, a, b)
    if len(replayed) < len(logged):
        peer, raw = logged[len(replayed)]
        msg = _decode(raw)
        return Difference(len(replayed), peer, msg.get_type() if msg else "?", None,
                          "logged", "not produced by the replay")
    return None


def describe_difference(i: int, a: tuple[str | None, bytes], b: tuple[str, bytes]) -> Difference:
    """Name the message type and first differing field of two frames."""
    ma, mb = _decode(a[1]), _decode(b[1])
    ta = ma.get_type() if ma else "?"
    if a[0] != b[0]:
        return Difference(i, a[0], ta, "peer", a[0], b[0])
    if ma is None or mb is None or ma.get_type() != mb.get_type():
        return Difference(i, a[0], ta, "type", ta, mb.get_type() if mb else "?")
    da, db = ma.to_dict(), mb.to_dict()
    for key in da:
        if da[key] != db.get(key):
            return Difference(i, a[0], ta, key, da[key], db.get(key))
    for key, get in (("seq", lambda m: m.get_seq()), ("sysid", lambda m: m.get_srcSystem()),
                     ("compid", lambda m: m.get_srcComponent())):
        if get(ma) != get(mb):
            return Difference(i, a[0], ta, key, get(ma), get(mb))
    return Difference(i, a[0], ta, "bytes", a[1].hex(), b[1].hex())


def actuator_difference(logged: list[tuple[str | None, bytes]],
                        replayed: list[tuple[str, bytes]]) -> dict[str, Any]:
    """Frames answering the same time_usec: how many differ, RMS/max |delta| of the 4 controls."""
    def controls(frames):
        out = {}
        for peer, raw in frames:
            if peer == "bridge":
                m = _decode(raw)
                if m is not None and m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    out[m.time_usec] = list(m.controls[:4])
        return out
    a, b = controls(logged), controls(replayed)
    common = sorted(set(a) & set(b))
    deltas = [abs(x - y) for t in common for x, y in zip(a[t], b[t])]
    return {"frames_compared": len(common),
            "frames_different": sum(1 for t in common if a[t] != b[t]),
            "controls_rms_delta": math.sqrt(sum(d * d for d in deltas) / len(deltas)) if deltas else None,
            "controls_max_delta": max(deltas) if deltas else None}


# -- metrics for the comparison -------------------------------------------------------------
def log_statistics(path: str) -> dict[str, Any]:
    """``companion.metrics.flight_metrics`` of a log plus the wind max error and MPC solve-time
    and region-change statistics (units: m, m/s, ms)."""
    from companion.logread import TopicCache, open_log
    from companion.metrics import METRIC_TOPICS, flight_metrics

    reader = TopicCache(open_log(path), METRIC_TOPICS)
    missions = list(reader.json_messages("/mission/state"))
    total = missions[-1][1].get("count", 0) if missions else 0
    stats = flight_metrics(path, total, reader=reader, wind_max=True)
    stats.update(mpc_statistics(list(reader.json_messages("/mpc/output"))))
    return stats


def mpc_statistics(records: list[tuple[int, Any]]) -> dict[str, Any]:
    """Region changes per controller and solve-time mean/max (ms) of the MPC records."""
    last: dict[str, Any] = {}
    changes = 0
    times = []
    for _, r in records:
        name = r.get("controller", "")
        if not name.startswith("mpc"):
            continue
        if name in last and r.get("region") != last[name]:
            changes += 1
        last[name] = r.get("region")
        if r.get("solve_time_s") is not None:
            times.append(r["solve_time_s"] * 1e3)
    return {"mpc_region_changes": changes,
            "mpc_solve_mean_ms": sum(times) / len(times) if times else None,
            "mpc_solve_max_ms": max(times) if times else None}


def comparison_table(comparison: dict[str, tuple[Any, Any]]) -> str:
    """The old/new side-by-side table (Markdown)."""
    def fmt(v: Any) -> str:
        if v is None:
            return "n/a"
        return f"{v:.3f}" if isinstance(v, float) else str(v)
    lines = ["| quantity | logged | what-if |", "|---|---:|---:|"]
    labels = dict((k, label) for label, k in COMPARISON_ROWS)
    for key, (a, b) in comparison.items():
        lines.append(f"| {labels.get(key, key)} | {fmt(a)} | {fmt(b)} |")
    return "\n".join(lines)


# -- the whole replay -----------------------------------------------------------------------
def replay(path: str, out_path: str | None = None, *, estimator: str | None = None,
           sets: dict[str, float] | None = None) -> ReplayResult:
    """Replay the log at ``path`` (see the module docstring); writes ``out_path`` if given
    (a what-if replay always needs one: its comparison is computed from the two logs)."""
    from companion.logger import FlightLog
    from companion.logread import open_log

    sets = sets or {}
    reader = open_log(path)
    run = run_metadata(reader)
    changes: dict[str, Any] = dict(sets)
    if estimator is not None and estimator != run.get("estimator"):
        changes["estimator"] = estimator
    if changes and out_path is None:
        raise ReplayError("a what-if replay (--estimator/--set) needs -o OUT.mcap")
    log = None
    attachments = reader.attachments()   # read once (a damaged log is scanned for them)
    if out_path is not None:
        if Path(out_path).resolve() == Path(path).resolve():
            raise ReplayError(f"-o {out_path}: would overwrite the log being replayed")
        log = FlightLog(out_path, metadata=_out_metadata(reader, run, changes))
        _copy_extras(reader, attachments, log)
    try:
        state = attached_state(reader, attachments)
        core = build_core(run, changes.get("estimator"), sets, log,
                          None if state is None else state.params)
        if state is not None:
            core.restore(state, "log attachment")
        note = controller_note(reader, core)
        inbound, replayed = feed(core, reader)
    finally:
        if log is not None:
            log.close()
    logged = [(peer, raw) for _, peer, raw in reader.mavlink_frames("out")]
    diff = first_difference(logged, replayed)
    info = reader.info
    result = ReplayResult(
        log=str(path), out_log=out_path, inbound=inbound, outbound=len(replayed),
        logged=len(logged), compared=min(len(logged), len(replayed)),
        matches=diff is None and (info.damaged or len(replayed) == len(logged)),
        difference=diff, damaged=info.damaged, recovered_messages=info.message_count,
        bytes_used=info.bytes_used, file_size=info.file_size, changes=changes,
        notes=[note] if note else [])
    if diff is None and not info.damaged and len(replayed) != len(logged):
        result.difference = Difference(len(logged), "?", "?", None, "end of the log",
                                       f"{len(replayed) - len(logged)} more replayed")
    if changes:
        old, new = log_statistics(path), log_statistics(out_path)
        result.comparison = {k: (old.get(k), new.get(k)) for _, k in COMPARISON_ROWS}
        result.actuator_difference = actuator_difference(logged, replayed)
    return result


def report_lines(r: ReplayResult) -> list[str]:
    """What ``mpflight replay`` prints."""
    lines = list(r.notes)
    if r.damaged:
        lines.append(f"damaged log: recovered {r.recovered_messages} messages "
                     f"({r.bytes_used} of {r.file_size} bytes); replayed {r.inbound} inbound "
                     f"messages, compared the {r.compared} recovered outbound messages "
                     f"({r.outbound - r.compared} more replayed beyond the recovered log)")
    if not r.changes:
        if r.matches:
            lines.append(f"replay matches: {r.compared} messages")
        else:
            lines.append("replay differs: " + (r.difference.describe() if r.difference else "?"))
        return lines
    lines.append("what-if replay: " + ", ".join(f"{k}={v}" for k, v in r.changes.items())
                 + f" -> {r.out_log}")
    lines.append(OPEN_LOOP_NOTE)
    if r.difference is not None:
        lines.append("first change: " + r.difference.describe())
    ad = r.actuator_difference
    if ad:
        lines.append(f"actuator commands: {ad['frames_different']} of {ad['frames_compared']} "
                     f"frames differ, max |delta| {ad['controls_max_delta'] or 0.0:.4f}")
    lines.append(comparison_table(r.comparison))
    return lines
