"""pymavlink's ``MAV_IGNORE_CRC`` switch (for reading damaged captures) is not honoured by the
live endpoints: with it set, a frame whose CRC fails is still malformed, counted and dropped, on
every decoding path of the bridge (the lockstep answer's fast path, the plain-frame decoder, the
byte parser), of the companion and of the ground station (docs/bridge.md, "Bad CRCs").
pymavlink reads the variable when its dialect is imported, so each case runs in a fresh
interpreter with it set."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: builds three datagrams, each a good frame with a bad CRC, and decodes them (``bad`` false:
#: the same datagrams with their CRCs intact) with the bridge's link and the companion's parser
SCRIPT = r"""
import json, sys
from pymavlink.dialects.v20 import common as m
from sim_bridge.mavlink_io import MavlinkLink
from companion.link.endpoint import Parser

bad = sys.argv[1] == "bad"
mav = m.MAVLink(None, 1, 1)
def frame(msg):
    raw = bytearray(msg.pack(mav))
    if bad:
        raw[-1] ^= 0x5A
    return bytes(raw)
answer = frame(m.MAVLink_hil_actuator_controls_message(8333, [0.1] * 16, 128, 1))
heartbeat = m.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3).pack(mav)
plain = heartbeat + frame(m.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
parsed = b"\x00" + frame(m.MAVLink_attitude_message(20, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
link, parser = MavlinkLink(("127.0.0.1", 0), None), Parser()
out = {}
for name, data in (("answer", answer), ("plain", plain), ("parsed", parsed)):
    before = link.counters.malformed
    bridge = [x.get_type() for x in link.decode(data)]
    companion = [r.msg.get_type() for r in parser.parse(data)]
    out[name] = {"bridge": bridge, "bridge_malformed": link.counters.malformed - before,
                 "companion": companion}
out["companion_counters"] = dict(parser.counters)
link.close()
print(json.dumps(out))
"""

#: the ground station of ``mpflight fly`` and the harness (which import neither the bridge nor
#: the companion's link): a vehicle's good HEARTBEAT and ATTITUDE, then the same two with bad
#: CRCs, sent to a GcsClient over loopback; what it took, and whether its children would see
#: the switch
GCS_SCRIPT = r"""
import json, os, socket, time
from mpflight.gcs_client import GcsClient
from pymavlink.dialects.v20 import common as m

gcs = GcsClient()
mav = m.MAVLink(None, 1, 1)
def frames(bad):
    out = b""
    for msg in (m.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3),
                m.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)):
        raw = bytearray(msg.pack(mav))
        if bad:
            raw[-1] ^= 0x5A
        out += bytes(raw)
    return out
vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for bad in (False, True):
    vehicle.sendto(frames(bad), gcs.address)
got, deadline = [], time.monotonic() + 10.0
while len(got) < 2 and time.monotonic() < deadline:
    got += [x.get_type() for x in gcs.poll(0.2)]
got += [x.get_type() for x in gcs.poll(0.5)]   # the bad datagram, if it is let through
vehicle.close()
gcs.close()
print(json.dumps({"gcs": got, "environment": os.environ.get("MAV_IGNORE_CRC")}))
"""


def _run(script: str, *args: str) -> dict:
    env = {**os.environ, "MAV_IGNORE_CRC": "1"}
    r = subprocess.run([sys.executable, "-c", script, *args], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _decode(bad: bool) -> dict:
    return _run(SCRIPT, "bad" if bad else "good")


@pytest.fixture(scope="module")
def decoded() -> tuple[dict, dict]:
    return _decode(bad=False), _decode(bad=True)


def test_good_frames_are_decoded_with_the_switch_set(decoded):
    good, _ = decoded
    assert good["answer"]["bridge"] == ["HIL_ACTUATOR_CONTROLS"]
    assert good["plain"]["bridge"] == ["HEARTBEAT", "ATTITUDE"]
    assert good["parsed"]["bridge"] == ["ATTITUDE"]
    assert [good[k]["companion"] for k in ("answer", "plain", "parsed")] == \
        [["HIL_ACTUATOR_CONTROLS"], ["HEARTBEAT", "ATTITUDE"], ["ATTITUDE"]]
    assert good["answer"]["bridge_malformed"] == good["plain"]["bridge_malformed"] == 0
    assert good["parsed"]["bridge_malformed"] == 1             # the junk byte before the frame
    assert good["companion_counters"].get("crc_errors", 0) == 0


def test_a_bad_crc_is_malformed_whatever_mav_ignore_crc_says(decoded):
    _, bad = decoded
    # the bridge: the lockstep answer's fast path, the plain-frame decoder, the byte parser
    assert bad["answer"] == {"bridge": [], "bridge_malformed": 1, "companion": []}
    assert bad["plain"]["bridge"] == ["HEARTBEAT"] and bad["plain"]["bridge_malformed"] == 1
    assert bad["parsed"]["bridge"] == [] and bad["parsed"]["bridge_malformed"] == 2
    # the companion: only the good heartbeat gets through, the bad CRCs are counted
    assert bad["plain"]["companion"] == ["HEARTBEAT"] and bad["parsed"]["companion"] == []
    assert bad["companion_counters"].get("crc_errors", 0) == 3, bad["companion_counters"]


def test_the_ground_station_drops_bad_crcs_whatever_mav_ignore_crc_says():
    out = _run(GCS_SCRIPT)
    assert out["gcs"] == ["HEARTBEAT", "ATTITUDE"]    # the good datagram only, not twice
    assert out["environment"] is None                 # nor would its children honour the switch
