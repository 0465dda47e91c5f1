"""MAVProxy (unchanged, headless, driven over its stdin) flies the default mission through
``mpflight sitl --home-item``.

Issue 8, item 5. ``mpflight sitl --home-item`` (lockstep; ArduPilot's mission numbering, whose
item 0 is home, as MAVProxy and WPL files expect) sends its telemetry to the port where MAVProxy
listens (``--master=udpin:``). Typed into MAVProxy's console, as a user would: ``param fetch``,
``param show``, ``wp load missions/default.waypoints`` (its own WPL importer), ``wp list`` (the
download, compared with the file), ``arm throttle``, ``mode AUTO``; then the test waits for the
vehicle's "Mission complete", types ``mode RTL`` and ``watch GLOBAL_POSITION_INT`` and sees the
vehicle circle over home for 40 s of simulated time. Then the companion's MCAP log says what
MAVProxy sent.

Waits are on MAVProxy's printed lines and on the simulated time in the messages it prints
(``time_boot_ms``); wall-clock timeouts only guard against a hang. MAVProxy is stopped at
teardown (SIGTERM, then SIGKILL), and so is ``mpflight sitl``, pass or fail.
"""
from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from companion.flight.mission_files import load_mission
from companion.link.vehicle import Mode
from tests.clients_sitl import (RTL_WATCH_S, WAYPOINTS, check_flight_commands,
                                check_over_home, check_upload, describe, describe_acks, gcs_sent,
                                sitl_process, spawn, vehicle_sent)
from tests.gcs_fake import free_udp_port

#: wall-clock guards: a console reply, and the whole flight (about 210 s simulated)
REPLY_WALL_S = 60.0
FLIGHT_WALL_S = 900.0
#: a waypoint line of ``wp list``: command frame lat lon alt p1= ... (MAVProxy's format)
WP_LINE = re.compile(r"(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=")
#: a line of ``watch GLOBAL_POSITION_INT``
GPI_LINE = re.compile(r"GLOBAL_POSITION_INT \{time_boot_ms : (\d+), lat : (-?\d+), lon : (-?\d+)")


class Console:
    """MAVProxy as a subprocess: commands typed on its stdin, its stdout collected by a thread."""

    def __init__(self, argv: list[str], cwd: Path) -> None:
        self.child = spawn("MAVProxy", argv, stdin=subprocess.PIPE, cwd=cwd)
        self.proc = self.child.proc
        self.lines: list[str] = []
        self.typed: list[str] = []
        self._cond = threading.Condition()
        self._mark = 0          # lines before this index were printed before the last command
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in iter(self.proc.stdout.readline, ""):
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def type(self, command: str) -> None:
        """Type one console command; later :meth:`expect` calls look at lines printed after it."""
        with self._cond:
            self._mark = len(self.lines)
        self.typed.append(command)
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = REPLY_WALL_S) -> re.Match:
        """The first line printed since the last typed command that matches ``pattern``."""
        return self.collect(pattern, lambda found: len(found) >= 1, timeout_s)[0]

    def collect(self, pattern: str, enough, timeout_s: float = REPLY_WALL_S) -> list[re.Match]:
        """The matches of ``pattern`` among the lines printed since the last typed command,
        waiting until ``enough(matches)`` holds (so the order of a command's replies, e.g. an
        ACK and the HEARTBEAT showing the new mode, does not matter)."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                found = [m for line in self.lines[self._mark:] if (m := rx.search(line))]
                if enough(found):
                    return found
                left = end - time.monotonic()
                assert left > 0 and self.proc.poll() is None, (
                    f"MAVProxy: not enough lines matching {pattern!r} within {timeout_s:g} s "
                    f"(exit {self.proc.poll()}); typed {self.typed}; last lines:\n"
                    + "\n".join(self.lines[-30:]))
                self._cond.wait(min(left, 1.0))

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self.child.stop(grace_s=5.0)


def _mavproxy(port: int, state_dir: Path) -> Console:
    """``mavproxy.py --master=udpin:127.0.0.1:<port>`` with its default modules, no map/console
    window, run in ``state_dir`` (it writes ``mav.tlog`` there)."""
    state_dir.mkdir(parents=True, exist_ok=True)
    return Console([sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}",
                    f"--state-basedir={state_dir}"], cwd=state_dir)


def _wpl_rows(path: Path) -> list[tuple[int, int, float, float, float]]:
    """(command, frame, lat, lon, alt) of each row of a QGC WPL 110 file."""
    rows = []
    for line in path.read_text().splitlines()[1:]:
        f = line.split("\t")
        rows.append((int(f[3]), int(f[2]), float(f[8]), float(f[9]), float(f[10])))
    return rows


def _fly(mp: Console) -> dict:
    out: dict = {}
    mp.expect(r"Detected vehicle 1:1")
    mp.expect(r"Mode LOITER")
    mp.type("param fetch")
    out["param_count"] = int(mp.expect(r"Received (\d+) parameters").group(1))
    mp.type("param show AIRSPEED_CRUISE")
    out["cruise"] = float(mp.expect(r"AIRSPEED_CRUISE\s+([-\d.]+)").group(1))
    mp.type(f"wp load {WAYPOINTS}")
    out["loaded"] = int(mp.expect(r"Loaded (\d+) waypoints from").group(1))
    out["upload_ack"] = mp.expect(r"Got MISSION_ACK: TYPE_MISSION: (\w+)").group(1)
    mp.type("wp list")
    count = int(mp.expect(r"Requesting (\d+) waypoints").group(1))
    listed = mp.collect(WP_LINE.pattern, lambda found: len(found) >= count)
    out["listed"] = [(int(g[0]), int(g[1]), float(g[2]), float(g[3]), float(g[4]))
                     for g in (m.groups() for m in listed)]
    mp.type("arm throttle")
    out["arm"] = mp.expect(r"COMPONENT_ARM_DISARM: (\w+)").group(1)
    mp.type("mode AUTO")
    out["auto"] = mp.expect(r"DO_SET_MODE: (\w+)").group(1)
    mp.expect(r"Mode AUTO")
    mp.expect(r"Mission complete", timeout_s=FLIGHT_WALL_S)
    mp.type("mode RTL")
    out["rtl"] = mp.expect(r"DO_SET_MODE: (\w+)").group(1)
    mp.expect(r"Mode RTL")
    mp.type("watch GLOBAL_POSITION_INT")
    watched = mp.collect(GPI_LINE.pattern, lambda found: len(found) > 1 and (
        int(found[-1].group(1)) - int(found[0].group(1)) >= RTL_WATCH_S * 1000))
    seen = [(int(t), int(lat) * 1e-7, int(lon) * 1e-7) for t, lat, lon in
            (m.groups() for m in watched)]
    mp.type("watch")
    out["rtl_positions"] = seen
    out["waypoint_lines"] = [int(m.group(1)) for line in mp.lines
                             if (m := re.fullmatch(r"(?:\w+> )?waypoint (\d+)", line))]
    return out


def test_mavproxy_flies_the_default_waypoints_through_mpflight_sitl(tmp_path):
    client_port = free_udp_port()
    with sitl_process(tmp_path, client_port, "--home-item") as sitl:
        mp = _mavproxy(client_port, tmp_path / "mavproxy")
        try:
            out = _fly(mp)
        finally:
            mp.close()
            print("MAVProxy printed (last 40 lines):\n" + "\n".join(mp.lines[-40:]))
    assert mp.proc.poll() is not None
    mission = load_mission(WAYPOINTS)
    assert out["param_count"] == 19 and out["cruise"] == 23.0
    rows = _wpl_rows(WAYPOINTS)
    assert out["loaded"] == len(rows) == 8 and out["upload_ack"] == "ACCEPTED"
    # ArduPilot numbering: the download's item 0 is home (GLOBAL, AMSL), then the file's rows
    assert len(out["listed"]) == len(rows)
    for (cmd, frame, lat, lon, alt), (cmd2, frame2, lat2, lon2, alt2) in zip(rows, out["listed"]):
        assert (cmd, frame) == (cmd2, frame2)
        assert abs(lat - lat2) < 1e-7 and abs(lon - lon2) < 1e-7 and abs(alt - alt2) < 1e-3
    assert (out["arm"], out["auto"], out["rtl"]) == ("ACCEPTED",) * 3
    # MAVProxy showed every mission item becoming current (wire numbers 1..7)
    assert set(range(1, 8)) <= set(out["waypoint_lines"]), out["waypoint_lines"]
    check_over_home((mission.home_lat, mission.home_lon),
                    [(lat, lon) for _, lat, lon in out["rtl_positions"]])
    sent, answered = gcs_sent(sitl.log), vehicle_sent(sitl.log)
    print("MAVProxy typed:", mp.typed)
    print("MAVProxy sent:", describe(sent))
    print("vehicle answered MAVProxy:", describe_acks(answered))
    # MAVProxy tries MAVFTP first (NAKed), then the parameter protocol
    kinds = [m.get_type() for _, m in sent]
    assert "FILE_TRANSFER_PROTOCOL" in kinds and "PARAM_REQUEST_LIST" in kinds
    # all 8 rows go on the wire, home row 0 included (the vehicle skips it: --home-item)
    check_upload(sent, [(c, f, round(la * 1e7), round(lo * 1e7), al) for c, f, la, lo, al in rows])
    # ArduPlane's mode numbers, which MAVProxy uses for a generic fixed wing: DO_SET_MODE with
    # custom mode 10 (AUTO), 11 (RTL)
    check_flight_commands(sent, answered, [("MAV_CMD_COMPONENT_ARM_DISARM", (1,)),
                                           ("MAV_CMD_DO_SET_MODE", (1, int(Mode.AUTO))),
                                           ("MAV_CMD_DO_SET_MODE", (1, int(Mode.RTL)))])
