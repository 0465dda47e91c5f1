"""Helpers for the end-to-end tests: run ``mpflight fly`` as a subprocess, read its outputs."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MISSION = ROOT / "missions" / "default.waypoints"
FLY_TIMEOUT_S = 900
#: wall-clock guard of killed_flight's wait for a flush (one a second): only a hang trips it
FLUSH_GUARD_S = 60.0


@dataclass
class FlyRun:
    returncode: int
    summary: dict | None
    stdout: str
    stderr: str
    log: Path


def fly(tmp: Path, name: str, *options: str, mission: Path | None = DEFAULT_MISSION) -> FlyRun:
    """``mpflight fly [mission] options --log tmp/name.mcap --summary tmp/name.json``."""
    log, summary = tmp / f"{name}.mcap", tmp / f"{name}.json"
    cmd = [sys.executable, "-m", "mpflight", "fly"] + ([str(mission)] if mission else [])
    cmd += [*options, "--log", str(log), "--summary", str(summary)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=FLY_TIMEOUT_S, cwd=ROOT)
    data = json.loads(summary.read_text()) if summary.exists() else None
    return FlyRun(p.returncode, data, p.stdout, p.stderr, log)


def air_state_errors(log: Path, skip_s: float = 5.0):
    """Per control step after ``skip_s``, as numpy arrays: the MPCs' u_a, w_a (/mpc/output
    mpc_lon x[0:2]) and v_a (mpc_lat x[0]) minus the truth's, m/s, (n, 3); the true bank, rad,
    (n,). The truth: /truth/state's body velocity minus /truth/wind's, deviations from the
    model's wings-level trim. In a turn the law's w_a is a deviation from the steady turn's at
    its bank reference (lateral x[5]): that offset (``SteadyTurn.offsets``, at the true
    airspeed) is added back, so the errors are the air data's own."""
    import numpy as np

    from companion.flight.autopilot import DEFAULT_MODEL
    from companion.logread import open_log
    from companion.flight.steady_turn import SteadyTurn
    from contract.linear_model import LinearModel
    from contract.rotation import quat_to_dcm

    model = LinearModel.load(DEFAULT_MODEL)
    trim, turn = model.trim, SteadyTurn(model)
    reader = open_log(log)
    truth = list(reader.json_messages("/truth/state"))
    wind = list(reader.json_messages("/truth/wind"))
    t_truth, t_wind = np.array([t for t, _ in truth]), np.array([t for t, _ in wind])
    errors, bank, lon = [], [], None
    for t, rec in reader.json_messages("/mpc/output"):
        if rec["controller"] == "mpc_lon":
            lon = rec
            continue
        if rec["controller"] != "mpc_lat" or lon is None or t < skip_s * 1e9:
            continue
        i, j = np.searchsorted(t_truth, t, "right") - 1, np.searchsorted(t_wind, t, "right") - 1
        if i < 0 or j < 0:
            continue                  # before the first truth: nothing to compare with
        st, w = truth[i][1], wind[j][1]["wind_ned_mps"]
        dcm = quat_to_dcm(st["q"])
        u, v, wb = dcm.T @ (np.asarray(st["v_ned_mps"]) - np.asarray(w))
        w_a = lon["x"][1] + turn.offsets(rec["x"][5], math.sqrt(u * u + v * v + wb * wb))[0]
        errors.append((lon["x"][0] - (u - trim["u"]), w_a - (wb - trim["w"]),
                       rec["x"][0] - (v - trim["v"])))
        bank.append(math.atan2(dcm[2, 1], dcm[2, 2]))
    return np.array(errors), np.array(bank)


def actuator_frames(log: Path) -> list[bytes]:
    """The raw HIL_ACTUATOR_CONTROLS frames the companion sent to the bridge, in order, one per
    sensor frame: the answer to a re-sent frame (the same bytes again, sent when a wall-clock
    lockstep timeout made the bridge re-send its HIL_SENSOR) is left out, since how many
    re-sends a run sees depends on the machine's load, not on the flight."""
    from companion.logread import open_log
    frames: list[bytes] = []
    for _, peer, raw in open_log(log).mavlink_frames("out"):
        if peer == "bridge" and (not frames or raw != frames[-1]):
            frames.append(raw)
    return frames


def killed_flight(tmp: Path, *, wind: str, seed: int, start_mission: bool,
                  kill_after_ms: int) -> tuple[Path, int, int]:
    """Fly the default mission with a real bridge/companion pair (``mpflight.harness``), SIGKILL
    the companion once the GCS has seen ``kill_after_ms`` of simulation time and the log, read
    while it is written, holds that time (the logger flushes every second of wall time; waiting
    for the flush itself, not a fixed wall time, holds on a loaded machine). Returns (its log,
    the sim time in ms the GCS had seen, the messages the log held then). Since it waits (up to
    ``FLUSH_GUARD_S``) until the log holds the GCS's time, a flush period longer than a second
    would pass here: the period itself is tested in ``tests/test_logger.py``
    (``test_flushes_after_a_second_of_wall_time_on_the_next_write``); what a caller can check
    is that the killed log still reads at least what it read before the kill (the kill may cut
    a chunk being written).

    ``start_mission``: upload, arm and start the mission; else the aircraft loiters at its start
    without a mission."""
    import os
    import signal
    import time

    from companion.logread import open_log
    from mpflight.harness import start_sitl

    with start_sitl(wind=wind, seed=seed, log=tmp / "k.mcap") as gcs:
        if start_mission:
            gcs.fly(DEFAULT_MISSION)
        # the wait counts from the first time stamp (>= 0): kill_after_ms needs at most that
        # long, plus a margin for the stream's period
        gcs.wait_message("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms >= kill_after_ms,
                         timeout=kill_after_ms / 1000.0 + 5.0, what="the flight got going")
        seen_ms = int(gcs.sim_time_s * 1000.0)
        deadline = time.monotonic() + FLUSH_GUARD_S
        while ((info := open_log(gcs.log).info).end_time_ns or 0) < seen_ms * 1_000_000:
            assert time.monotonic() < deadline, \
                f"{gcs.log} did not reach {seen_ms} ms within {FLUSH_GUARD_S} s: no flush"
            gcs.client.poll(0.2)
        os.kill(gcs.pair.companion.proc.pid, signal.SIGKILL)
        gcs.pair.companion.proc.wait(10)
    return gcs.log, seen_ms, info.message_count
