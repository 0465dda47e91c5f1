"""MAVLink 2 signing on the GCS link (issue 8, item 6).

The process test starts the real bridge and companion with ``--signing-key`` on the harness
(``mpflight.harness``, ``sitl(signing_key=...)``) and talks to it over UDP: one GCS without a
key, one with a wrong key (``SitlGcs.another_gcs``), one with the key. Each tries to upload a
mission, arm, change a parameter and change the mode; answers are waited for in simulated time.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from companion.link.gcs import GcsLink
from companion.link.signing import SigningKeyError, load_key, requires_signature
from companion.link.wire import make_mav, pack
from companion.link.endpoint import Parser
from companion.logread import FlightLogReader
from companion.mission import MissionItem
from mpflight.harness import SitlGcs
from pymavlink.dialects.v20 import common as M

SEED = 8_2026
HOME = (52.0722, -0.6161, 100.0)


def _key(seed: int) -> bytes:
    import numpy as np
    return np.random.default_rng(seed).bytes(32)


# -- the key file ----------------------------------------------------------------------------
def test_key_file_raw_or_hex(tmp_path):
    key = _key(SEED)
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "hex").write_text(key.hex() + "\n")
    (tmp_path / "HEX").write_text("  " + key.hex().upper() + "  \n")
    assert load_key(tmp_path / "raw") == load_key(tmp_path / "hex") == load_key(tmp_path / "HEX") == key


@pytest.mark.parametrize("content", [b"", b"short", b"z" * 64, bytes(33), b"ab" * 31])
def test_bad_key_files_are_refused_without_showing_the_content(tmp_path, content):
    path = tmp_path / "bad.key"
    path.write_bytes(content)
    with pytest.raises(SigningKeyError) as err:
        load_key(path)
    assert str(path) in str(err.value)
    if len(content) > 3:
        assert content.decode("latin-1") not in str(err.value)
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_key(tmp_path / "missing.key")


def test_which_messages_need_a_signature():
    mav = make_mav(255, 190)
    need = [mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
            mav.command_int_encode(1, 1, 0, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0, 0, 0, 0),
            mav.mission_count_encode(1, 1, 3, 0), mav.mission_clear_all_encode(1, 1, 0),
            mav.mission_item_int_encode(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 0, 0, 50, 0),
            mav.param_set_encode(1, 1, b"WP_RADIUS", 40, 9), mav.set_mode_encode(1, 1, 10),
            mav.mission_set_current_encode(1, 1, 2)]
    free = [mav.heartbeat_encode(6, 8, 0, 0, 0), mav.param_request_list_encode(1, 1),
            mav.mission_request_list_encode(1, 1, 0), mav.mission_request_int_encode(1, 1, 0, 0),
            mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0),
            mav.mission_ack_encode(1, 1, 0, 0)]
    assert all(requires_signature(m) for m in need)
    assert not any(requires_signature(m) for m in free)


def test_parser_tells_signed_unsigned_and_wrongly_signed_apart():
    key = _key(SEED)
    signed, wrong, plain = make_mav(255, 190), make_mav(254, 190), make_mav(253, 190)
    from companion.link.signing import setup_signing
    setup_signing(signed, key, sign_outgoing=True)
    setup_signing(wrong, _key(SEED + 1), sign_outgoing=True)
    parser = Parser(key)
    frames = {name: pack(m, m.heartbeat_encode(6, 8, 0, 0, 0))
              for name, m in (("signed", signed), ("wrong", wrong), ("plain", plain))}
    got = {name: parser.parse(f, ("127.0.0.1", i))[0].msg.get_signed()
           for i, (name, f) in enumerate(frames.items())}
    assert got == {"signed": True, "wrong": False, "plain": False}
    assert (parser.counters["signed"], parser.counters["bad_signatures"],
            parser.counters["unsigned"]) == (1, 1, 1)
    # a replayed signed frame (same timestamp) is no longer signed
    assert not parser.parse(frames["signed"], ("127.0.0.1", 0))[0].msg.get_signed()


def test_link_refuses_unsigned_commands_and_signs_its_output():
    key = _key(SEED)
    link = GcsLink(signing_key=key)
    gcs = make_mav(255, 190)
    parser = Parser(key)
    arm = gcs.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    msg = parser.parse(pack(gcs, arm), ("127.0.0.1", 1))[0].msg
    out = link.handle(msg, 0)
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [M.MAV_RESULT_DENIED]
    assert not link.vehicle.armed
    assert link.refused_unsigned == {"COMMAND_LONG": 1}
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert texts == ["Refused unsigned COMMAND_LONG from 255/190"]
    frame = link.encode(acks)[0]
    assert frame[2] & M.MAVLINK_IFLAG_SIGNED
    assert len(frame) == 10 + frame[1] + 2 + 13          # header, payload, CRC, signature


# -- the real vehicle over UDP -----------------------------------------------------------------
MISSION = [MissionItem(seq=k, frame=3, command=16, current=0, autocontinue=1, param1=0,
                       param2=0, param3=0, param4=float("nan"), x=HOME[0] + 0.004 * k,
                       y=HOME[1] + 0.004, z=80.0) for k in range(3)]
#: simulated seconds for an answer (the requests are answered in the loop's next step)
ANSWER_S = 5.0


def _mission_count(gcs: SitlGcs) -> int:
    """MISSION_REQUEST_LIST -> MISSION_COUNT (reading is allowed without the key)."""
    gcs.client.send(gcs.client.mav.mission_request_list_encode(1, 1, 0))
    count = gcs.wait_message("MISSION_COUNT", timeout=ANSWER_S).count
    gcs.client.send(gcs.client.mav.mission_ack_encode(1, 1, 0, 0))
    return count


def _try_everything(gcs: SitlGcs) -> dict:
    """Upload, arm, set a parameter, set the mode; what the vehicle shows afterwards."""
    client = gcs.client
    result = {"upload": client.upload(MISSION, timeout_s=5.0),
              "arm": client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=3.0)}
    client.send(client.mav.param_set_encode(1, 1, b"WP_RADIUS", 55.0, M.MAV_PARAM_TYPE_REAL32))
    client.send(client.mav.set_mode_encode(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 11))  # RTL
    # the vehicle handles one sender's datagrams in order: these answers come after the above
    client.send(client.mav.param_request_read_encode(1, 1, b"WP_RADIUS", -1))
    value = gcs.wait_message("PARAM_VALUE", lambda m: m.param_id == "WP_RADIUS", ANSWER_S)
    result["wp_radius"] = value.param_value
    result["mission_count"] = _mission_count(gcs)
    beat = gcs.wait_message("HEARTBEAT", lambda m: m.get_srcComponent() == 1, ANSWER_S)
    result["mode_rtl"] = beat.custom_mode == 11
    result["armed"] = bool(beat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    return result


def test_only_the_gcs_with_the_key_commands_the_vehicle(sitl, tmp_path):
    key = _key(SEED)
    key_file = tmp_path / "gcs.key"
    key_file.write_text(key.hex() + "\n")
    keyed = sitl(signing_key=key_file, controller="pid", estimator="none")   # signs with the key
    installed = _mission_count(keyed)
    assert installed != len(MISSION)
    results = {}
    # each GCS is made when its turn comes: the vehicle sends every answer to every GCS it has
    # heard, so an older socket holds the answers to the others' requests
    for name, k in (("no key", None), ("wrong key", _key(SEED + 1)), ("key", key)):
        gcs = keyed.another_gcs(k)
        beat = gcs.wait_message("HEARTBEAT", timeout=ANSWER_S, what=f"{name}: telemetry")
        assert beat.get_header().incompat_flags & M.MAVLINK_IFLAG_SIGNED   # signed output
        results[name] = _try_everything(gcs)
    keyed.pair.stop()
    companion = keyed.pair.companion
    out = "".join(companion.stdout)
    assert "READY" in out      # the companion's stdout was read (where a key must not appear)
    err = "".join(companion.stderr) + "".join(keyed.pair.bridge.stderr)
    for name in ("no key", "wrong key"):
        r = results[name]
        assert r["upload"] == M.MAV_MISSION_DENIED, (name, r)
        assert r["arm"] == M.MAV_RESULT_DENIED, (name, r)
        assert r["wp_radius"] == pytest.approx(30.0), (name, r)   # default kept
        assert r["mission_count"] == installed, (name, r)         # reading is allowed
        assert not r["mode_rtl"] and not r["armed"], (name, r)
    r = results["key"]
    assert r["upload"] == M.MAV_MISSION_ACCEPTED, r
    assert r["arm"] == M.MAV_RESULT_ACCEPTED, r
    assert r["wp_radius"] == pytest.approx(55.0), r
    assert r["mission_count"] == len(MISSION), r
    assert r["mode_rtl"] and r["armed"], r
    # the key appears nowhere: not on stdout/stderr, not in the (decompressed) log's
    # messages, metadata or attachments, raw or in hex
    log_bytes = _log_content(keyed.log)
    assert len(log_bytes) > 1000
    for form in (key, key.hex().encode(), key.hex().upper().encode()):
        assert form not in log_bytes
        assert form.decode("latin-1") not in out + err
    # refusals: a STATUSTEXT (at most 1/s of sim time) in the log, and per type on the exit
    # line: 2 GCSs x (arm; count; param; mode)
    assert b"Refused unsigned MISSION_COUNT from 255/190" in log_bytes
    assert ("refused unsigned COMMAND_LONG=2 MISSION_COUNT=2 PARAM_SET=2 SET_MODE=2"
            in err), err


def _log_content(path: Path) -> bytes:
    reader = FlightLogReader(path)
    parts = [m.data for m in reader.messages()]
    parts += [repr(meta).encode() for meta in reader.metadata()]
    parts += [a.data for a in reader.attachments()]
    return b"\n".join(parts)


@pytest.mark.slow
def test_fly_with_a_signing_key_completes_the_default_mission(tmp_path):
    from tests.fly_helpers import fly
    key_file = tmp_path / "gcs.key"
    key_file.write_bytes(_key(SEED))                      # raw form
    run = fly(tmp_path, "signed", "--signing-key", str(key_file))
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.summary["completed"] and run.summary["waypoints_reached"] == 7
