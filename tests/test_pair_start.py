"""The concurrent start and the quick end of a bridge/companion pair (``mpflight.pair``,
``mpflight.fly.fly``; issue 6's start-up speed): a child that cannot start is reported by name
with its own error, never a hang, and stops the other; a bad mission is refused before the bridge
sends a frame; ``--target -`` of the bridge; the tail after a completed mission."""
from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mpflight import fly as fly_mod
from mpflight import pair as pair_mod
from mpflight.fly import DEFAULT_MISSION
from mpflight.pair import Pair

#: wall seconds a failing start may take: both interpreters start, one fails at once (a
#: loaded 2-core machine takes a few seconds; a hang would be READY_TIMEOUT_S = 600)
FAIL_FAST_S = 60.0
BAD_MISSION = ("QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\t52.0722\t-0.6161\t100\t1\n"
               "1\t0\t3\t999\t0\t0\t0\t0\t52.08\t-0.61\t900\t1\n")


def _scenario(tmp_path: Path) -> Path:
    """The default flight's scenario file, as ``mpflight fly`` writes it."""
    import argparse
    parser = argparse.ArgumentParser()
    fly_mod.add_arguments(parser)
    args = parser.parse_args(["--log", str(tmp_path / "run.mcap")])
    _, _, _, text = fly_mod.prepare(args, DEFAULT_MISSION)
    path = tmp_path / "run.scenario.toml"
    path.write_text(text)
    return path


def _companion(tmp_path: Path, *extra: str, gcs_target: str = "none") -> list[str]:
    return ["--gcs-target", gcs_target, "--controller", "pid", "--estimator", "none",
            "--log", str(tmp_path / "run.mcap"), "--no-state", *extra]


def _failed_start(pair: Pair) -> tuple[str, float]:
    t0 = time.monotonic()
    with pytest.raises(RuntimeError) as err:
        pair.start()
    return str(err.value), time.monotonic() - t0


def test_a_mission_the_companion_refuses_stops_the_bridge_before_any_frame(tmp_path):
    bad = tmp_path / "unknown.waypoints"
    bad.write_text(BAD_MISSION)
    pair = Pair(_companion(tmp_path, "--mission", str(bad)), _scenario(tmp_path))
    text, took = _failed_start(pair)
    assert text.startswith("companion did not start (exit 2)"), text
    assert "unknown.waypoints" in text and "line 3" in text, text
    assert took < FAIL_FAST_S
    assert not pair.companion.alive() and not pair.bridge.alive()
    # the bridge never got its target: it sent nothing (no start line), and no log was written
    assert not any(pair_mod.BRIDGE_STARTED.search(line) for line in pair.bridge.stderr)
    assert not (tmp_path / "run.mcap").exists()


def test_a_bridge_that_cannot_start_is_named_with_its_error_and_stops_the_companion(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[wind]\nspeed_mps = 'fast'\n")
    pair = Pair(_companion(tmp_path), bad)
    text, took = _failed_start(pair)
    assert text.startswith("bridge ended (exit 2)") or text.startswith(
        "bridge did not start (exit 2)"), text
    assert "bad.toml" in text and "speed_mps" in text, text
    assert took < FAIL_FAST_S
    assert not pair.companion.alive() and not pair.bridge.alive()


def test_a_companion_that_cannot_bind_is_named_and_stops_the_bridge(tmp_path):
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        pair = Pair(_companion(tmp_path, "--gcs-port", f"127.0.0.1:{port}"), _scenario(tmp_path))
        text, took = _failed_start(pair)
    assert text.startswith("companion did not start (exit 1)") and "cannot bind" in text, text
    assert took < FAIL_FAST_S
    assert not pair.bridge.alive()


def test_a_bridge_that_does_not_start_in_time_is_a_clear_error_not_a_hang(tmp_path, monkeypatch):
    monkeypatch.setattr(pair_mod, "BRIDGE_START_TIMEOUT_S", 0.0)
    pair = Pair(_companion(tmp_path), _scenario(tmp_path))
    text, took = _failed_start(pair)
    assert text.startswith("bridge did not start within 0 s"), text
    assert took < FAIL_FAST_S
    assert not pair.companion.alive() and not pair.bridge.alive()


def test_started_pair_runs_in_lockstep_and_stops_with_the_bridge_counters(tmp_path):
    from mpflight.gcs_client import GcsClient

    client = GcsClient()
    pair = Pair(_companion(tmp_path, gcs_target=f"127.0.0.1:{client.address[1]}"),
                _scenario(tmp_path))
    try:
        with pair:
            assert pair.alive() and int(pair.ports["bridge"]) > 0 and pair.gcs_port > 0
            lines = "".join(pair.bridge.stderr)
            assert f"sending to 127.0.0.1:{pair.ports['bridge']}" in lines, lines
            # 2 s of simulation time (wall cap 120 s)
            assert client.wait_for("GLOBAL_POSITION_INT", 120.0,
                                   lambda m: m.time_boot_ms >= 2000) is not None
    finally:
        client.close()
    counters = pair.bridge_counters()
    assert pair.bridge.proc.returncode == 0 and pair.companion.proc.returncode == 0
    # the companion was stopped after the bridge's loop: every frame was answered in lockstep
    assert counters["frames"] >= 240 and counters["lockstep_timeouts"] == 0, counters
    assert counters["answers"] == counters["frames"], counters
    assert counters["stale_answers"] == 0, counters


@pytest.mark.parametrize("stdin,error", [("", "stdin ended before a HOST:PORT line"),
                                         ("nonsense\n", "bad address 'nonsense'")])
def test_bridge_target_from_stdin_refuses_what_is_not_an_address(stdin, error):
    p = subprocess.run([sys.executable, "-m", "sim_bridge", "--target", "-", "--port",
                        "127.0.0.1:0", "--duration", "1"], input=stdin, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and error in p.stderr, p.stderr
    assert "trimmed, reading the target" in p.stderr


class _Client:
    """A GCS client stand-in: ``poll`` delivers the scripted MISSION_ITEM_REACHED seqs (one
    list per call) after the mission state is COMPLETE from the first call on."""

    def __init__(self, script: list[list[int]]) -> None:
        self.script = list(script)
        self.polls = 0
        self.reached: list[int] = []
        self.seen: dict[str, int] = {}
        self.mission_state = 0
        self.last_time_ms = 0
        self.vehicle = None

    def fly_mission(self, mission) -> None:
        pass

    def poll(self, timeout_s: float = 0.0) -> list:
        self.polls += 1
        self.mission_state = mavlink2.MISSION_STATE_COMPLETE
        self.reached += self.script.pop(0) if self.script else []
        return []


class _Pair:
    gcs_port = 1

    @staticmethod
    def alive() -> bool:
        return True


@pytest.mark.parametrize("script,polls,reached", [
    ([[0, 1, 2, 3, 4, 5, 6]], 1, 7),                      # all there with COMPLETE: no tail
    ([[0, 1, 2, 3, 4, 5], [], [6]], 3, 7),                # the last one comes two polls later
])
def test_fly_stops_polling_once_complete_and_every_item_reached(script, polls, reached):
    from companion.flight.mission_files import load_mission
    mission = load_mission(DEFAULT_MISSION)
    assert len(mission.items) == 7
    client = _Client(script)
    seen = fly_mod.fly(_Pair(), client, mission, 3600.0, 60.0)
    assert seen["end_reason"] == "complete"
    assert client.polls == polls and len(seen["gcs_reached"]) == reached


def test_fly_gives_up_on_a_lost_mission_item_reached_after_the_cap(monkeypatch):
    from companion.flight.mission_files import load_mission
    monkeypatch.setattr(fly_mod, "TAIL_CAP_S", 0.05)
    client = _Client([[0, 1, 2, 3, 4, 5]])               # item 6's REACHED never comes
    seen = fly_mod.fly(_Pair(), client, load_mission(DEFAULT_MISSION), 3600.0, 60.0)
    assert seen["end_reason"] == "complete" and seen["gcs_reached"] == [0, 1, 2, 3, 4, 5]
    assert client.polls >= 2      # it did wait (polls of 0.02 s until the cap)


def test_the_companions_controller_build_lines_are_shown_as_they_come(tmp_path, capsys):
    """A first run builds the explicit controllers before the companion is READY (about 10 s
    on the default configuration): every line the build prints starts with ``BUILD_LINE``, and
    a child's stderr line with that prefix reaches this process's stderr while the child still
    runs (the child waits on its stdin until the line has been seen); other lines stay
    collected only."""
    from companion.flight.autopilot import Autopilot
    from tests.autopilot_cases import small_config

    Autopilot.load(config=small_config(), cache=tmp_path)
    built = capsys.readouterr().err.splitlines()
    assert len(built) >= 3 and all(line.startswith(pair_mod.BUILD_LINE) for line in built)

    script = ("import sys\n"
              f"print({built[0]!r}, file=sys.stderr, flush=True)\n"
              "print('mpflight companion: something else', file=sys.stderr, flush=True)\n"
              "sys.stdin.readline()\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    wake = threading.Event()
    child = pair_mod.Child("companion", proc, wake=wake, relay=pair_mod.BUILD_LINE)
    try:
        while len(child.stderr) < 2:        # both lines collected, the child still waiting
            assert wake.wait(FAIL_FAST_S), child.stderr
            wake.clear()
        assert child.alive()
        assert capsys.readouterr().err == built[0] + "\n"
    finally:
        proc.stdin.write("\n")
        proc.stdin.flush()
        proc.wait(FAIL_FAST_S)
        child.collected()
    assert child.stderr == [built[0] + "\n", "mpflight companion: something else\n"]
