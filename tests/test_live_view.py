"""The live Foxglove view (`mpflight sitl/fly --foxglove PORT`): the companion serves its log's
channels over the Foxglove WebSocket protocol (subprotocol foxglove.sdk.v1) while it flies; a client
subscribing to a channel gets the same JSON, at the same simulation log times, as the MCAP file."""
from __future__ import annotations

import json
import struct

import orjson
from websockets.sync.client import connect

from companion.logread import FlightLogReader

SUBPROTOCOL = "foxglove.sdk.v1"   # foxglove-sdk 0.30 speaks only this (the ws-protocol v1 messages)
MESSAGE_DATA = 0x01        # binary opcode: u32 subscription id, u64 log time ns, payload
TOPIC = "/mavlink/in/HIL_SENSOR"
WANTED = 200               # messages received live before the check


def _advertised(ws, topic: str) -> dict:
    """The channel advertising ``topic`` (channels are advertised as the log creates them)."""
    while True:
        msg = ws.recv(timeout=60)
        if isinstance(msg, str):
            body = json.loads(msg)
            if body["op"] == "advertise":
                for channel in body["channels"]:
                    if channel["topic"] == topic:
                        return channel


def test_a_foxglove_client_sees_the_log_live(sitl):
    gcs = sitl(foxglove="0", controller="pid", estimator="none")
    url = gcs.pair.ports["foxglove"]
    assert url.startswith("ws://127.0.0.1:")                     # loopback by default
    with connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        info = json.loads(ws.recv(timeout=60))
        assert info["op"] == "serverInfo" and info["name"] == "mpflight"
        channel = _advertised(ws, TOPIC)
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}))
        live = []
        while len(live) < WANTED:
            msg = ws.recv(timeout=60)
            if isinstance(msg, bytes) and msg[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", msg, 1)
                assert sub == 7
                live.append((log_time, orjson.loads(msg[13:])))
    gcs.pair.stop()
    for log_time, body in live:
        assert log_time == body["time_usec"] * 1000               # simulation time, ns
    times = [t for t, _ in live]
    assert times == sorted(times) and len(set(times)) == len(times)
    # what was streamed is what was logged
    logged = dict(FlightLogReader(gcs.log).json_messages(TOPIC))
    assert all(logged[t] == body for t, body in live)
