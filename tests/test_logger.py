"""The MCAP flight log writer, checked with the mcap library's own reader and with jsonschema."""
from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message

from companion.logger import (LOCATION_FIX, MAX_PENDING, WRITERS, FlightLog, encode_json,
                              infer_json_schema)
from companion.logread import open_log
from tests.log_traffic import frames, mavlink

N_FRAMES = 500   # 2 s of simulated lockstep traffic
MISSION = b"QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.39\t8.54\t500\t1\n"


def _write_typical_log(path: Path, compression: str = "zstd", writer: str = "foxglove") -> list:
    logged = list(frames(N_FRAMES, seed=7))
    with FlightLog(str(path), metadata={"seed": 7, "estimator": "mhe", "wind": [6.0, 270.0]},
                   compression=compression, chunk_size=64 * 1024, writer=writer) as log:
        log.attach("mission.waypoints", MISSION, "text/plain")
        for i, f in enumerate(logged):
            log.mavlink(f.direction, f.raw, f.msg, f.time_ns, f.peer)
            if f.direction == "out" and f.msg.msgname == "HIL_ACTUATOR_CONTROLS":
                log.topic("/estimator/wind", "mpflight.WindEstimate",
                          {"wind_ned_mps": [1.5, -5.8, 0.0], "covariance": np.eye(3) * 0.04,
                           "solve_time_s": 1e-4, "step": i}, f.time_ns)
                log.truth("wind", {"wind_ned_mps": [1.4, -5.9, 0.05]}, f.time_ns)
                log.location("/location", 47.3977 + i * 1e-7, 8.5455, 500.0, f.time_ns)
        log.metadata("controllers", {"lateral_hash": "abc123", "regions": 57})
    return logged


@pytest.fixture(scope="module")
def typical_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    return path, _write_typical_log(path)


def _read_all(path: Path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    return summary, messages, metadata, attachments


def test_schemas_are_valid_json_schema_objects_and_every_message_matches(typical_log):
    path, _ = typical_log
    summary, messages, _, _ = _read_all(path)
    schemas = {}
    for schema in summary.schemas.values():
        assert schema.encoding == "jsonschema"
        body = json.loads(schema.data)
        assert body["type"] == "object"
        jsonschema.Draft202012Validator.check_schema(body)
        schemas[schema.id] = jsonschema.Draft202012Validator(body)
    # one schema per MAVLink type, though HEARTBEAT goes in and out and to both peers
    names = Counter(s.name for s in summary.schemas.values())
    assert names["mavlink.HEARTBEAT"] == 1 and max(names.values()) == 1
    n_json = 0
    for schema, channel, message in messages:
        if channel.message_encoding == "json":
            schemas[schema.id].validate(json.loads(message.data))
            n_json += 1
    assert n_json > N_FRAMES * 3


def test_counts_and_raw_bytes_are_exact_and_reparse_with_pymavlink(typical_log):
    path, logged = typical_log
    summary, messages, _, _ = _read_all(path)
    n_controls = sum(f.msg.msgname == "HIL_ACTUATOR_CONTROLS" for f in logged)
    # raw + decoded per MAVLink frame, and three internal topics per actuator frame
    assert summary.statistics.message_count == 2 * len(logged) + 3 * n_controls
    assert len(messages) == summary.statistics.message_count
    # file order (what iter_messages(log_time_order=False) gives) is the order of the calls
    calls = []
    for f in logged:
        calls += [(f"/mavlink/{f.direction}/raw", f.time_ns), (f"/mavlink/{f.direction}/{f.msg.msgname}", f.time_ns)]
        if f.direction == "out" and f.msg.msgname == "HIL_ACTUATOR_CONTROLS":
            calls += [("/estimator/wind", f.time_ns), ("/truth/wind", f.time_ns), ("/location", f.time_ns)]
    assert [(c.topic, m.log_time) for _, c, m in messages] == calls

    for direction in ("in", "out"):
        raw = [(c.metadata["peer"], m.log_time, m.data) for _, c, m in messages
               if c.topic == f"/mavlink/{direction}/raw"]
        expected = [(f.peer, f.time_ns, f.raw) for f in logged if f.direction == direction]
        assert raw == expected
    parser = mavlink.MAVLink(None)
    inbound = [f for f in logged if f.direction == "in"]
    raw_in = [m.data for _, c, m in messages if c.topic == "/mavlink/in/raw"]
    for frame, data in zip(inbound, raw_in):
        again = parser.parse_char(data)
        assert again.msgname == frame.msg.msgname and again.to_dict() == frame.msg.to_dict()


def test_decoded_json_holds_the_fields_and_header(typical_log):
    path, logged = typical_log
    _, messages, _, _ = _read_all(path)
    decoded = [(c.topic, c.metadata["peer"], json.loads(m.data)) for _, c, m in messages
               if c.topic.startswith("/mavlink/") and not c.topic.endswith("/raw")]
    assert len(decoded) == len(logged)
    for frame, (topic, peer, payload) in zip(logged, decoded):
        assert topic == f"/mavlink/{frame.direction}/{frame.msg.msgname}" and peer == frame.peer
        fields = frame.msg.to_dict()
        fields.pop("mavpackettype")
        assert {k: payload[k] for k in fields} == fields   # JSON round-trips floats exactly
        header = frame.msg.get_header()
        assert (payload["_sysid"], payload["_compid"], payload["_seq"]) == (
            header.srcSystem, header.srcComponent, header.seq)
    controls = next(p for t, _, p in decoded if t == "/mavlink/out/HIL_ACTUATOR_CONTROLS")
    assert len(controls["controls"]) == 16


def test_metadata_attachment_internals_and_location_fix(typical_log):
    path, logged = typical_log
    summary, messages, metadata, attachments = _read_all(path)
    assert metadata["run"] == {"seed": "7", "estimator": "mhe", "wind": "[6.0,270.0]"}
    assert metadata["controllers"] == {"lateral_hash": "abc123", "regions": "57"}
    assert {"python", "pymavlink", "mcap", "mpflight"} <= metadata["versions"].keys()
    assert [(a.name, a.media_type, a.data) for a in attachments] == [
        ("mission.waypoints", "text/plain", MISSION)]
    by_topic = Counter(c.topic for _, c, _ in messages)
    n_controls = sum(f.msg.msgname == "HIL_ACTUATOR_CONTROLS" for f in logged)
    assert by_topic["/estimator/wind"] == by_topic["/truth/wind"] == by_topic["/location"] == n_controls
    wind = next(json.loads(m.data) for _, c, m in messages if c.topic == "/estimator/wind")
    assert wind["covariance"] == (np.eye(3) * 0.04).tolist()
    schema, _, fix = next((s, c, m) for s, c, m in messages if c.topic == "/location")
    assert schema.name == LOCATION_FIX
    body = json.loads(fix.data)
    assert body["latitude"] == pytest.approx(47.3977) and body["position_covariance"] == [0.0] * 9
    assert body["timestamp"] == {"sec": fix.log_time // 10**9, "nsec": fix.log_time % 10**9}


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions_read_back(tmp_path, compression):
    path = tmp_path / f"{compression}.mcap"
    logged = _write_typical_log(path, compression)
    summary, messages, _, _ = _read_all(path)
    assert {ci.compression for ci in summary.chunk_indexes} == {"" if compression == "none" else "lz4"}
    raw = [m.data for _, c, m in messages if c.topic == "/mavlink/in/raw"]
    assert raw == [f.raw for f in logged if f.direction == "in"]


def _everything(path: Path) -> tuple:
    """What a log promises, read back by companion.logread: every message with its topic, times,
    file position, bytes, channel (encoding, metadata) and schema; metadata; attachments."""
    reader = open_log(path)
    messages = [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data,
                 m.channel.message_encoding, dict(m.channel.metadata),
                 None if m.schema is None else (m.schema.name, m.schema.encoding, m.schema.data))
                for m in reader.messages()]
    attachments = [(a.name, a.media_type, a.data, a.log_time, a.create_time)
                   for a in reader.attachments()]
    return messages, reader.metadata(), attachments, reader.info.topic_counts


def test_both_writers_write_the_same_log(tmp_path):
    """foxglove-sdk's writer (the default) and the mcap package's keep the same promises: the
    same messages in the same order, channels, schemas, metadata records and attachment."""
    assert set(WRITERS) == {"foxglove", "mcap"}
    logged = _write_typical_log(tmp_path / "fg.mcap", writer="foxglove")
    _write_typical_log(tmp_path / "py.mcap", writer="mcap")
    native, python = _everything(tmp_path / "fg.mcap"), _everything(tmp_path / "py.mcap")
    n_controls = sum(f.msg.msgname == "HIL_ACTUATOR_CONTROLS" for f in logged)
    assert len(native[0]) == 2 * len(logged) + 3 * n_controls
    assert native == python
    # file order is the write order, across channels: the raw frames as they were logged
    assert [m[4] for m in native[0] if m[0].endswith("/raw")] == [f.raw for f in logged]
    assert dict(native[1])["versions"]["foxglove-sdk"] != "not installed"
    # the chunk size is honoured: chunks close once past 64 KiB of records (a record is < 2 KiB)
    sizes = {}
    for name in ("fg", "py"):
        with open(tmp_path / f"{name}.mcap", "rb") as f:
            sizes[name] = [c.uncompressed_size for c in make_reader(f).get_summary().chunk_indexes]
    assert len(sizes["fg"]) > 5 and all(64 * 1024 <= n < 66 * 1024 for n in sizes["fg"][:-1])
    assert sizes["fg"] == sizes["py"]


def test_non_finite_floats_are_null_in_json_but_exact_in_raw(tmp_path):
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1.0, math.nan, math.inf, 0, 0, 0, 0)
    raw = bytes(msg.pack(sender))
    with FlightLog(str(tmp_path / "nan.mcap"), metadata={}) as log:
        log.mavlink("in", raw, mavlink.MAVLink(None).parse_char(raw), 5, "gcs")
    _, messages, _, _ = _read_all(tmp_path / "nan.mcap")
    (_, _, m_raw), (schema, _, m_json) = messages
    payload = json.loads(m_json.data)
    assert payload["param1"] == 1.0 and payload["param2"] is None and payload["param3"] is None
    jsonschema.validate(payload, json.loads(schema.data))
    assert m_raw.data == raw and math.isnan(mavlink.MAVLink(None).parse_char(m_raw.data).param2)


def test_flushes_after_a_second_of_wall_time_on_the_next_write(tmp_path):
    now = [100.0]
    flushed: list[int] = []
    path = tmp_path / "flush.mcap"
    log = FlightLog(str(path), metadata={}, clock=lambda: now[0], on_flush=flushed.append)
    for i in range(10):
        log.topic("/mission/state", "mpflight.MissionState", {"current": i}, i)
    now[0] += 0.999
    log.topic("/mission/state", "mpflight.MissionState", {"current": 10}, 10)
    assert flushed == []   # under a second: still in the open chunk
    now[0] += 0.002
    log.topic("/mission/state", "mpflight.MissionState", {"current": 11}, 11)
    assert flushed == [12] and log.flushed_count == 12
    log.topic("/mission/state", "mpflight.MissionState", {"current": 12}, 12)
    # while the writer is still open, the streaming reader already sees the 12 flushed messages
    with open(path, "rb") as f:
        seen = []
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Message):
                    seen.append(json.loads(record.data)["current"])
        except Exception:
            pass   # the file has no end yet
    assert seen == list(range(12))
    log.close()
    assert log.flushed_count == 13


def test_same_calls_give_the_same_message_sequence_whatever_the_flush_timing(tmp_path):
    logged = list(frames(100, seed=3))

    def write(path: Path, flush_every: int) -> list:
        with FlightLog(str(path), metadata={"seed": 3}, flush_interval_s=None) as log:
            for i, f in enumerate(logged):
                log.mavlink(f.direction, f.raw, f.msg, f.time_ns, f.peer)
                if i % flush_every == 0:
                    log.flush()
        return [(c.topic, m.log_time, m.sequence, m.data) for _, c, m in _read_all(path)[1]]

    first, second = write(tmp_path / "a.mcap", 7), write(tmp_path / "b.mcap", 50)
    assert first == second and len(first) == 2 * len(logged)


def test_deferred_writes_give_the_same_log_and_wait_only_until_drained(tmp_path):
    """defer=True only moves the writes in time: the messages read back are the same (topic,
    time, sequence, bytes) as written at once; nothing reaches the file before a drain."""
    logged = list(frames(200, seed=5))

    def write(path: Path, defer: bool) -> list:
        with FlightLog(str(path), metadata={"seed": 5}, defer=defer) as log:
            for i, f in enumerate(logged):
                log.mavlink(f.direction, f.raw, f.msg, f.time_ns, f.peer)
                if f.direction == "out":
                    log.topic("/estimator/wind", "mpflight.WindEstimate",
                              {"wind_ned_mps": [1.0, float(i), 0.0]}, f.time_ns)
                    log.location("/location", 47.39, 8.54, 500.0 + i, f.time_ns)
                if defer and i == 50:
                    assert log.message_count > 100 and log._pending
                    log.drain()
                    assert not log._pending
                    log.flush()
                    assert log.flushed_count == log.message_count
        return [(c.topic, m.log_time, m.sequence, m.data) for _, c, m in _read_all(path)[1]]

    direct, deferred = write(tmp_path / "a.mcap", False), write(tmp_path / "b.mcap", True)
    assert deferred == direct and len(direct) > 2 * len(logged)
    # the queue is bounded: a caller that never drains still has its log written
    with FlightLog(str(tmp_path / "c.mcap"), metadata={}, defer=True) as log:
        for i in range(3 * MAX_PENDING):
            log.topic("/mission/state", "mpflight.MissionState", {"current": i}, i)
        assert len(log._pending) < MAX_PENDING
    assert len(_read_all(tmp_path / "c.mcap")[1]) == 3 * MAX_PENDING


def test_bad_calls_are_clear_errors(tmp_path):
    with FlightLog(str(tmp_path / "logs" / "new" / "bad.mcap"), metadata={}) as log:
        frame = next(frames(1))
        with pytest.raises(ValueError, match="peer"):
            log.mavlink("in", frame.raw, frame.msg, 0, "autopilot")
        with pytest.raises(ValueError, match="direction"):
            log.mavlink("sideways", frame.raw, frame.msg, 0, "bridge")
        log.topic("/a", "mpflight.A", {"x": 1.0}, 0)
        with pytest.raises(ValueError, match="mpflight.A.*different"):
            log.topic("/b", "mpflight.A", {"y": 1.0}, 0)
        with pytest.raises(ValueError, match="slash"):
            log.topic("estimator", "mpflight.E", {"y": 1.0}, 0)
    # times outside MCAP's u64 ns are refused at the call, also when deferred; the log stays whole
    with FlightLog(str(tmp_path / "times.mcap"), metadata={}, defer=True) as log:
        log.mavlink("in", frame.raw, frame.msg, 5, "bridge")
        for bad_time in (-1, 2**64):
            with pytest.raises(ValueError, match=f"topic /mission/state: time {bad_time} ns is outside"):
                log.topic("/mission/state", "mpflight.MissionState", {"current": 1}, bad_time)
            with pytest.raises(ValueError, match="mavlink in from/to bridge: time"):
                log.mavlink("in", frame.raw, frame.msg, bad_time, "bridge")
        log.topic("/mission/state", "mpflight.MissionState", {"current": 1}, 2**64 - 1)
    assert [m.log_time_ns for m in open_log(tmp_path / "times.mcap").messages()] == [5, 5, 2**64 - 1]
    with pytest.raises(ValueError, match="writer must be one of"):
        FlightLog(str(tmp_path / "w.mcap"), metadata={}, writer="rosbag")
    with pytest.raises(ValueError, match="compression"):
        FlightLog(str(tmp_path / "x.mcap"), metadata={}, compression="gzip")


def test_inferred_schema_accepts_later_payloads_of_the_same_shape():
    first = {"mode": "explicit", "region": 3, "u": np.array([0.1, -0.2]), "ok": True,
             "x": [[1, 2], [3, 4]], "note": None}
    schema = infer_json_schema(first)
    jsonschema.Draft202012Validator.check_schema(schema)
    later = json.loads(encode_json({"mode": "fallback", "region": -1.5, "u": [math.nan, 0.3],
                                    "ok": False, "x": [[1.5, 2], [3, 4]], "note": "outside"}))
    jsonschema.validate(later, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**later, "ok": "yes"}, schema)


def test_json_encoding_of_numpy_values_bytes_and_non_finite_floats():
    payload = {"f32": np.float32(0.5), "i64": np.int64(3), "t": np.arange(6.0).reshape(2, 3).T,
               "text": b"ab\0\0", "nan": math.nan, "inf": [1.0, -math.inf]}
    assert json.loads(encode_json(payload)) == {
        "f32": 0.5, "i64": 3, "t": [[0.0, 3.0], [1.0, 4.0], [2.0, 5.0]], "text": "ab",
        "nan": None, "inf": [1.0, None]}
    with pytest.raises(TypeError, match="cannot log a value of type object"):
        encode_json({"x": object()})


def test_a_payload_that_is_not_json_names_the_topic(tmp_path):
    with FlightLog(str(tmp_path / "t.mcap"), metadata={}) as log:
        log.topic("/mpc/output", "mpflight.MpcOutput", {"u": 1.0}, 0)
        with pytest.raises(TypeError, match="topic /mpc/output: .*type set"):
            log.topic("/mpc/output", "mpflight.MpcOutput", {"u": {1, 2}}, 1)


def test_undecodable_frames_are_logged_raw_only(tmp_path):
    bad = mavlink.MAVLink_bad_data(b"\xfd\x01garbage", "invalid MAVLink CRC")
    unknown = mavlink.MAVLink_unknown(9999, b"abc")
    with FlightLog(str(tmp_path / "bad.mcap"), metadata={}) as log:
        log.mavlink("in", b"\xfd\x01garbage", bad, 1, "gcs")
        log.mavlink("in", b"\xfd\x03\x00\x00\x07\xff\xbe\x0f\x27\x00abc\x00\x00", unknown, 2, "gcs")
        log.mavlink("in", b"\xfe", None, 3, "bridge")
    _, messages, _, _ = _read_all(tmp_path / "bad.mcap")
    assert [(c.topic, c.metadata["peer"], m.data[:4]) for _, c, m in messages] == [
        ("/mavlink/in/raw", "gcs", b"\xfd\x01ga"), ("/mavlink/in/raw", "gcs", b"\xfd\x03\x00\x00"),
        ("/mavlink/in/raw", "bridge", b"\xfe")]


def test_header_fields_of_mavlink_1_frames_and_of_frames_too_short_to_hold_one(tmp_path):
    """_sysid/_compid/_seq come from the frame: MAVLink 2 and MAVLink 1 header layouts; from the
    parsed message's header when the bytes hold none."""
    from pymavlink.dialects.v10 import common as mavlink1
    v1 = mavlink1.MAVLink(None, srcSystem=42, srcComponent=7)
    v1.seq = 99
    heartbeat = mavlink1.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)
    raw_v1 = heartbeat.pack(v1)
    v2 = mavlink.MAVLink(None, srcSystem=11, srcComponent=22)
    v2.seq = 33
    heartbeat2 = mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)
    raw_v2 = heartbeat2.pack(v2)
    with FlightLog(str(tmp_path / "h.mcap"), metadata={}) as log:
        log.mavlink("in", raw_v1, heartbeat, 1, "gcs")
        log.mavlink("in", raw_v2, heartbeat2, 2, "gcs")
        log.mavlink("in", b"\xfd", heartbeat2, 3, "gcs")   # header from the parsed message
    decoded = [json.loads(m.data) for _, c, m in _read_all(tmp_path / "h.mcap")[1]
               if c.topic == "/mavlink/in/HEARTBEAT"]
    assert [(p["_sysid"], p["_compid"], p["_seq"]) for p in decoded] == [
        (42, 7, 99), (11, 22, 33), (11, 22, 33)]
    assert all(p["type"] == 1 and p["autopilot"] == 3 for p in decoded)
