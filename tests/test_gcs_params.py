"""Parameter protocol over the typed registry."""
from __future__ import annotations

import math

import pytest

from companion.link.gcs import GcsLink
from companion.link.params import INT32, REAL32, Param, Registry, default_params
from tests.gcs_fake import FakeGcs, M, texts, types


def _name(msg):
    return msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()


def test_request_list_sends_every_parameter_with_count_and_index():
    gcs = FakeGcs()
    values = gcs.send(gcs.mav.param_request_list_encode(1, 1))
    registry = gcs.link.params.registry
    assert len(values) == len(registry) >= 15
    assert [v.param_index for v in values] == list(range(len(registry)))
    assert all(v.param_count == len(registry) for v in values)
    by_name = {_name(v): v for v in values}
    assert by_name["AIRSPEED_CRUISE"].param_value == pytest.approx(23.0)
    assert by_name["AIRSPEED_CRUISE"].param_type == M.MAV_PARAM_TYPE_REAL32
    assert by_name["EST_HORIZON"].param_type == M.MAV_PARAM_TYPE_REAL32  # see params.py
    for required in ("BANK_LIMIT_DEG", "MPC_Q_ALT", "MPC_R_ELEV", "FS_GCS_ACTION",
                     "FS_GCS_TIMEOUT"):
        assert required in by_name
    assert all(len(p.name) <= 16 for p in default_params())


def test_read_by_name_and_by_index():
    gcs = FakeGcs()
    (v,) = gcs.send(gcs.mav.param_request_read_encode(1, 1, b"BANK_LIMIT_DEG", -1))
    assert _name(v) == "BANK_LIMIT_DEG" and v.param_value == 30.0
    (w,) = gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", v.param_index))
    assert _name(w) == "BANK_LIMIT_DEG"
    assert gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NO_SUCH", -1)) == []
    assert gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", 999)) == []


def test_set_accepted_calls_back_and_echoes():
    link = GcsLink()
    changes = []
    link.params.registry.on_change(lambda name, value: changes.append((name, value)))
    gcs = FakeGcs(link)
    (v,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"AIRSPEED_CRUISE", 26.5, REAL32))
    assert _name(v) == "AIRSPEED_CRUISE" and v.param_value == 26.5
    (v,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"EST_HORIZON", 25.0, INT32))
    assert v.param_value == 25.0 and v.param_type == REAL32
    gcs.send(gcs.mav.param_set_encode(1, 1, b"EST_HORIZON", 25.0, INT32))  # unchanged: no call
    assert changes == [("AIRSPEED_CRUISE", 26.5), ("EST_HORIZON", 25.0)]
    gcs.send(gcs.mav.param_set_encode(1, 1, b"BANK_LIMIT_DEG", 40.0, REAL32))
    assert link.params.registry.si("BANK_LIMIT_DEG") == pytest.approx(math.radians(40.0))


@pytest.mark.parametrize("name, value, why", [
    (b"AIRSPEED_CRUISE", 80.0, "outside [15, 35] m/s"),
    (b"BANK_LIMIT_DEG", 2.0, "outside [5, 45] deg"),
    (b"EST_HORIZON", 10.5, "not an integer"),
    (b"FS_GCS_TIMEOUT", math.nan, "not a finite number"),
    (b"MPC_R_ELEV", math.inf, "not a finite number"),
])
def test_refused_set_echoes_current_value_and_warns(name, value, why):
    gcs = FakeGcs()
    before = gcs.link.params.registry.get(name.decode())
    replies = gcs.send(gcs.mav.param_set_encode(1, 1, name, value, REAL32))
    assert replies[0].get_type() == "PARAM_VALUE" and replies[0].param_value == before
    assert why in texts(replies) and name.decode() in texts(replies)
    assert replies[-1].severity == M.MAV_SEVERITY_WARNING
    assert gcs.link.params.registry.get(name.decode()) == before


def test_unknown_parameter_set_and_other_targets():
    gcs = FakeGcs()
    replies = gcs.send(gcs.mav.param_set_encode(1, 1, b"NOPE", 1.0, REAL32))
    assert types(replies) == ["STATUSTEXT"] and "NOPE" in replies[0].text
    assert gcs.send(gcs.mav.param_set_encode(3, 1, b"AIRSPEED_CRUISE", 20.0, REAL32)) == []
    assert gcs.link.params.registry.get("AIRSPEED_CRUISE") == 23.0


def test_mavftp_is_refused_with_a_nak():
    gcs = FakeGcs()
    payload = [0] * 251
    payload[0], payload[3] = 7, 4          # seq 7, OpenFileRO
    (reply,) = gcs.send(gcs.mav.file_transfer_protocol_encode(0, 1, 1, payload))
    assert reply.get_type() == "FILE_TRANSFER_PROTOCOL" and reply.target_system == 255
    data = bytes(reply.payload)
    assert int.from_bytes(data[0:2], "little") == 8 and data[3] == 129 and data[5] == 4


def test_registry_rejects_bad_definitions():
    with pytest.raises(ValueError, match="1..16 characters"):
        Param("A_NAME_LONGER_THAN_16", REAL32, 1, 0, 2, "", "")
    with pytest.raises(ValueError, match="outside"):
        Param("X", REAL32, 5, 0, 2, "", "")
    with pytest.raises(ValueError, match="duplicate"):
        Registry([Param("X", REAL32, 1, 0, 2, "", ""), Param("X", INT32, 1, 0, 2, "", "")])
