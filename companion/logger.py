"""The MCAP flight log: every MAVLink message in and out, the companion's internals, truth.

Every topic, its schema, who writes it and its units and frames are documented in ONE place,
``docs/topics.md``; keep that table and this module in step.

The companion calls a :class:`FlightLog` from its single-threaded, deterministic core, in
processing order, with SIMULATION time (MAVLink ``time_usec`` * 1000 -> MCAP ``log_time`` in ns):

- :meth:`FlightLog.mavlink` writes the exact frame bytes on ``/mavlink/{in,out}/raw`` (schemaless,
  message encoding ``mavlink``: one complete MAVLink 1 or 2 frame a message, as on the wire) and
  the decoded message as JSON on ``/mavlink/{in,out}/<MSG_NAME>``, with a JSON Schema per message
  type generated from pymavlink's field definitions (:func:`mavlink_json_schema`). The link a
  message came from or went to (``bridge`` or ``gcs``) is in the channel metadata
  (``{"direction": ..., "peer": ...}``): one channel per (direction, peer) on the same topic.
- :meth:`FlightLog.topic` writes internal topics as JSON with a schema given or derived from the
  first payload (:func:`infer_json_schema`); :meth:`FlightLog.truth` writes ``/truth/...``;
  :meth:`FlightLog.location` writes ``foxglove.LocationFix``.
- every MCAP message carries a global ``sequence`` number (0, 1, 2, ... in write order, modulo
  2**32), so replay can restore the exact processing order even among equal log times.

Determinism: payloads hold no wall-clock values; the wall clock only decides when a chunk is
flushed (at least every ``flush_interval_s`` seconds, checked on each write), so two runs with the
same seed give the same message sequence although their chunk boundaries may differ. A process
killed with SIGKILL loses only its open chunk (see ``companion.logread`` to read or recover it).

JSON: compact, UTF-8; non-finite floats (NaN, inf) are written as ``null`` (JSON has no NaN), so
float fields are typed ``["number", "null"]``; the raw bytes stay authoritative. Numpy scalars and
arrays are converted to Python numbers and lists; ``bytes`` in a char field become text.
"""
from __future__ import annotations

import keyword
import os
import time
from collections.abc import Callable, Mapping
from importlib import metadata as importlib_metadata
from typing import Any

import orjson
from mcap.writer import CompressionType, Writer

#: MCAP encodings used in the log
SCHEMA_ENCODING = "jsonschema"
JSON_ENCODING = "json"
RAW_ENCODING = "mavlink"

DIRECTIONS = ("in", "out")
PEERS = ("bridge", "gcs")

#: topics written by this module itself; the internals' names are in docs/topics.md
RAW_TOPIC = "/mavlink/{direction}/raw"
DECODED_TOPIC = "/mavlink/{direction}/{name}"
RUN_METADATA = "run"
VERSIONS_METADATA = "versions"
LOG_FORMAT_VERSION = "1"

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

#: names of the MAVLink header fields added to every decoded message
HEADER_FIELDS = ("_sysid", "_compid", "_seq")

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}

#: Foxglove's well-known ``foxglove.LocationFix`` JSON Schema (fields and types as Foxglove
#: defines them; ``color`` is optional there too).
LOCATION_FIX_SCHEMA: dict[str, Any] = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of the message",
        },
        "frame_id": {
            "type": "string",
            "description": "Frame for the sensor. Latitude and longitude readings are at the "
                           "origin of the frame.",
        },
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in meters"},
        "position_covariance": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
            "description": "Position covariance (m^2) defined relative to a tangential plane "
                           "through the reported position. The components are East, North, and "
                           "Up (ENU), in row-major order.",
        },
        "position_covariance_type": {
            "title": "foxglove.PositionCovarianceType",
            "description": "If `position_covariance` is available, `position_covariance_type` "
                           "must be set to indicate the type of covariance.",
            "oneOf": [
                {"title": "UNKNOWN", "const": 0},
                {"title": "APPROXIMATED", "const": 1},
                {"title": "DIAGONAL_KNOWN", "const": 2},
                {"title": "KNOWN", "const": 3},
            ],
        },
        "color": {
            "title": "foxglove.Color",
            "description": "Color used to visualize the location",
            "type": "object",
            "properties": {c: {"type": "number"} for c in ("r", "g", "b", "a")},
            "required": ["r", "g", "b", "a"],
        },
    },
    "required": ["timestamp", "frame_id", "latitude", "longitude", "altitude",
                 "position_covariance", "position_covariance_type"],
}
LOCATION_FIX = "foxglove.LocationFix"
_ZERO_COVARIANCE = [0.0] * 9
#: writes a deferred log queues at most before it drains by itself
MAX_PENDING = 4096


# --------------------------------------------------------------------------------------- JSON
def _json_default(obj: Any) -> Any:
    """Convert what orjson does not take natively: bytes, non-contiguous numpy arrays."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, (bytes, bytearray)):
        return bytes(obj).split(b"\0", 1)[0].decode("utf-8", "replace")
    raise TypeError(f"cannot log a value of type {type(obj).__name__} as JSON: {obj!r}")


def encode_json(payload: Any) -> bytes:
    """Compact UTF-8 JSON of ``payload`` (orjson); NaN and infinities become ``null``."""
    try:
        return orjson.dumps(payload, default=_json_default, option=orjson.OPT_SERIALIZE_NUMPY)
    except orjson.JSONEncodeError as exc:
        raise TypeError(f"cannot log this payload as JSON: {exc.__cause__ or exc}") from None


def _schema_bytes(schema: Mapping[str, Any]) -> bytes:
    return orjson.dumps(schema, option=orjson.OPT_SORT_KEYS)


# ------------------------------------------------------------------------------- JSON Schema
def _field_schema(ctype: str, length: int, description: str) -> dict[str, Any]:
    """JSON Schema of one MAVLink field of C type ``ctype`` (``length`` > 0 for arrays)."""
    if ctype == "char":
        item: dict[str, Any] = {"type": "string", "maxLength": max(length, 1)}
        length = 0
    elif ctype in ("float", "double"):
        item = {"type": ["number", "null"]}
    else:
        lo, hi = _INT_RANGES.get(ctype, (None, None))
        item = {"type": "integer"}
        if lo is not None:
            item.update(minimum=lo, maximum=hi)
    if length:
        item = {"type": "array", "items": item, "minItems": length, "maxItems": length}
    if description:
        item["description"] = description
    return item


def _field_description(msg_cls: type, name: str, ctype: str) -> str:
    parts = [f"{ctype}"]
    unit = getattr(msg_cls, "fieldunits_by_name", {}).get(name)
    if unit:
        parts.append(f"unit {unit}")
    enum = getattr(msg_cls, "fieldenums_by_name", {}).get(name)
    if enum:
        parts.append(f"enum {enum}")
    display = getattr(msg_cls, "fielddisplays_by_name", {}).get(name)
    if display:
        parts.append(display)
    return ", ".join(parts)


def mavlink_json_schema(msg_cls: type) -> dict[str, Any]:
    """JSON Schema of a pymavlink message class, from its field definitions.

    Types from ``fieldtypes`` (integers with their C range, floats as number-or-null, char
    arrays as strings, other arrays with their fixed length), units, enums and display hints
    from pymavlink in each field's description, plus the header fields of :data:`HEADER_FIELDS`.
    """
    lengths = dict(zip(msg_cls.ordered_fieldnames, msg_cls.array_lengths))
    properties: dict[str, Any] = {}
    for name, ctype in zip(msg_cls.fieldnames, msg_cls.fieldtypes):
        properties[name] = _field_schema(ctype, lengths.get(name, 0),
                                         _field_description(msg_cls, name, ctype))
    for name, what in zip(HEADER_FIELDS, ("system id", "component id", "packet sequence")):
        properties[name] = _field_schema("uint8_t", 0, f"MAVLink header: {what}")
    return {
        "title": f"mavlink.{msg_cls.msgname}",
        "description": f"MAVLink message {msg_cls.msgname} (id {msg_cls.id}) decoded by pymavlink; "
                       "the exact frame is on /mavlink/<direction>/raw",
        "type": "object",
        "properties": properties,
        "required": list(properties),
    }


def _merge_item_schemas(items: list[dict[str, Any]]) -> dict[str, Any]:
    if not items:
        return {}
    first = items[0]
    if all(item == first for item in items):
        return first
    return {}


def infer_json_schema(value: Any) -> dict[str, Any]:
    """A JSON Schema describing ``value`` (the first payload of a topic).

    Numbers (int or float) are ``["number", "null"]`` so a later float or NaN in a field first
    seen as an int still matches; ``None`` allows anything; arrays take the common schema of their
    items (anything when they differ); objects require every key seen.
    """
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, (int, float)):
        return {"type": ["number", "null"]}
    if isinstance(value, str):
        return {"type": "string"}
    if value is None:
        return {}
    if isinstance(value, Mapping):
        props = {str(k): infer_json_schema(v) for k, v in value.items()}
        return {"type": "object", "properties": props, "required": list(props)}
    if isinstance(value, (list, tuple)):
        return {"type": "array", "items": _merge_item_schemas([infer_json_schema(v) for v in value])}
    if hasattr(value, "tolist"):
        return infer_json_schema(value.tolist())
    if isinstance(value, (bytes, bytearray)):
        return {"type": "string"}
    raise TypeError(f"cannot derive a JSON Schema for a value of type {type(value).__name__}")


# ------------------------------------------------------------------------------------ helpers
def _frame_header(raw: bytes, msg: Any) -> tuple[int, int, int]:
    """(system id, component id, sequence) of a frame: from the bytes, else the parsed header."""
    if len(raw) >= 7 and raw[0] == 0xFD:
        return raw[5], raw[6], raw[4]
    if len(raw) >= 5 and raw[0] == 0xFE:
        return raw[3], raw[4], raw[2]
    header = msg.get_header() if hasattr(msg, "get_header") else None
    if header is None:
        return 0, 0, 0
    return header.srcSystem, header.srcComponent, header.seq


def _stringify(data: Mapping[str, Any], what: str) -> dict[str, str]:
    """A metadata record's values as strings: str kept, anything else as compact JSON."""
    out: dict[str, str] = {}
    for key, value in data.items():
        if not isinstance(key, str):
            raise TypeError(f"{what}: metadata keys must be strings, got {key!r}")
        out[key] = value if isinstance(value, str) else encode_json(value).decode()
    return out


def software_versions() -> dict[str, str]:
    """Versions of Python and of the packages a run depends on (for the ``versions`` record)."""
    import platform

    from mpflight import __version__

    versions = {"python": platform.python_version(), "log_format": LOG_FORMAT_VERSION,
                "mpflight": __version__}
    for dist in ("pymavlink", "mcap", "numpy", "scipy", "jsbsim", "piqp", "daqp"):
        try:
            versions[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            versions[dist] = "not installed"
    return versions


def _payload_builder(names: tuple[str, ...]) -> Callable[[Any, tuple[int, int, int]], dict[str, Any]]:
    """``f(msg, header)`` -> the decoded-JSON dict of a message type with fields ``names`` and
    the :data:`HEADER_FIELDS` from ``header``, compiled once per type into one dict display
    (as ``dataclasses`` compiles its ``__init__``): half the cost of zipping the keys with an
    attrgetter's values, on every MAVLink message logged. The names are pymavlink's field
    names, checked to be identifiers."""
    bad = [n for n in names if not n.isidentifier() or keyword.iskeyword(n) or n.startswith("_")]
    if bad:
        raise ValueError(f"not a MAVLink field name: {bad}")
    items = [f"{name!r}: m.{name}" for name in names]
    items += [f"{name!r}: h[{k}]" for k, name in enumerate(HEADER_FIELDS)]
    return eval(f"lambda m, h: {{{', '.join(items)}}}", {})  # noqa: S307 - names checked above


class _MavlinkType:
    """What the log caches per MAVLink message name: the payload builder and the schema id."""

    __slots__ = ("payload", "schema_id")

    def __init__(self, msg_cls: type, schema_id: int):
        self.payload = _payload_builder(tuple(msg_cls.fieldnames))
        self.schema_id = schema_id


# ---------------------------------------------------------------------------------- the log
class FlightLog:
    """An MCAP flight log being written (see the module docstring and docs/topics.md).

    Args:
        path: the ``.mcap`` file to create (overwritten; missing directories are made).
        metadata: the run's configuration, written as the metadata record ``run`` (values that
            are not strings are stored as compact JSON). A ``versions`` record is added too.
        chunk_size: bytes of uncompressed records after which a chunk is closed.
        compression: ``"zstd"``, ``"lz4"`` or ``"none"``.
        flush_interval_s: wall-clock seconds after which the next write flushes the open chunk
            to the file (None: only on :meth:`flush`, size and :meth:`close`).
        on_flush: called after every flush with the number of messages then in the file.
        clock: the wall clock used for ``flush_interval_s`` (seconds; for tests).
        defer: queue the writes (the MAVLink messages' JSON encoding and every MCAP write) until
            :meth:`drain`, so a caller can answer first and log after: the companion process
            sends its answer to the bridge, then drains while the bridge steps its physics.
            Sequence numbers, times, order and errors in the arguments are fixed at the call;
            at most ``MAX_PENDING`` writes wait (more drain at once), and :meth:`flush`,
            :meth:`metadata`, :meth:`attach` and :meth:`close` drain first.
    """

    def __init__(
        self,
        path: str,
        *,
        metadata: Mapping[str, Any],
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        flush_interval_s: float | None = 1.0,
        on_flush: Callable[[int], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        defer: bool = False,
    ):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
        self.path = str(path)
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile="", library=f"mpflight logger {LOG_FORMAT_VERSION}")
        self._schemas: dict[str, tuple[int, bytes]] = {}
        self._raw_channels: dict[tuple[str, str], int] = {}
        self._mav_types: dict[str, _MavlinkType] = {}
        self._mav_channels: dict[tuple[str, str, str], int] = {}
        self._mav_routes: dict[tuple[str, str, str], tuple[int, int | None, _MavlinkType | None]] = {}
        self._topic_channels: dict[str, int] = {}
        self._sequence = 0
        self._last_time_ns = 0
        self._flushed = 0
        self._flush_interval = flush_interval_s
        self._on_flush = on_flush
        self._clock = clock
        self._last_flush = clock()
        self._closed = False
        self._defer = defer
        self._pending: list[tuple[Callable[..., None], tuple]] = []
        self.metadata(RUN_METADATA, metadata)
        self.metadata(VERSIONS_METADATA, software_versions())
        self._file.flush()   # header and metadata survive even a kill before the first chunk

    # -- counters
    @property
    def message_count(self) -> int:
        """Messages written so far (all topics)."""
        return self._sequence

    @property
    def flushed_count(self) -> int:
        """Messages in the file as of the last flush (what a SIGKILL now would keep at least)."""
        return self._flushed

    # -- registration (once per schema name / channel)
    def _schema_id(self, name: str, schema: Mapping[str, Any], topic: str) -> int:
        data = _schema_bytes(schema)
        known = self._schemas.get(name)
        if known is not None:
            if known[1] != data:
                raise ValueError(f"topic {topic}: schema {name!r} is already registered with a "
                                 "different definition; use another schema name")
            return known[0]
        if schema.get("type") != "object":
            raise ValueError(f"topic {topic}: schema {name!r} must describe a JSON object")
        schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, data)
        self._schemas[name] = (schema_id, data)
        return schema_id

    def _raw_channel(self, direction: str, peer: str) -> int:
        key = (direction, peer)
        channel = self._raw_channels.get(key)
        if channel is None:
            if direction not in DIRECTIONS or peer not in PEERS:
                raise ValueError(f"mavlink: direction must be one of {DIRECTIONS} and peer one of "
                                 f"{PEERS}, got direction={direction!r} peer={peer!r}")
            channel = self._writer.register_channel(
                RAW_TOPIC.format(direction=direction), RAW_ENCODING, 0,
                {"direction": direction, "peer": peer})
            self._raw_channels[key] = channel
        return channel

    def _mavlink_channel(self, direction: str, peer: str, msg: Any) -> tuple[int, _MavlinkType]:
        name = msg.msgname
        mtype = self._mav_types.get(name)
        if mtype is None:
            topic = DECODED_TOPIC.format(direction=direction, name=name)
            schema_id = self._schema_id(f"mavlink.{name}", mavlink_json_schema(type(msg)), topic)
            mtype = self._mav_types[name] = _MavlinkType(type(msg), schema_id)
        key = (direction, peer, name)
        channel = self._mav_channels.get(key)
        if channel is None:
            channel = self._writer.register_channel(
                DECODED_TOPIC.format(direction=direction, name=name), JSON_ENCODING,
                mtype.schema_id, {"direction": direction, "peer": peer})
            self._mav_channels[key] = channel
        return channel, mtype

    # -- writing
    def _add(self, channel: int, time_ns: int, data: bytes) -> None:
        seq = self._sequence
        self._sequence = seq + 1
        self._last_time_ns = time_ns
        if self._defer:
            self._queue(self._write, (channel, time_ns, data, seq))
        else:
            self._write(channel, time_ns, data, seq)

    def _write(self, channel: int, time_ns: int, data: bytes, seq: int) -> None:
        self._writer.add_message(channel, time_ns, data, time_ns, seq & 0xFFFFFFFF)

    def _queue(self, write: Callable[..., None], args: tuple) -> None:
        self._pending.append((write, args))
        if len(self._pending) >= MAX_PENDING:
            self.drain()

    def drain(self) -> None:
        """Carry out the queued writes (``defer``), in call order; then flush if due."""
        if self._pending:
            self._write_pending()
            self._after_write()

    def _write_pending(self) -> None:
        pending, self._pending = self._pending, []
        for write, args in pending:
            write(*args)

    def _after_write(self) -> None:
        if self._flush_interval is not None and self._clock() - self._last_flush >= self._flush_interval:
            self.flush()

    def mavlink(self, direction: str, raw: bytes, msg: Any, time_ns: int, peer: str) -> None:
        """Log one MAVLink frame received (``"in"``) from or sent (``"out"``) to ``peer``.

        Args:
            raw: the complete frame exactly as on the wire (logged byte for byte).
            msg: the pymavlink message parsed from or packed into ``raw``; None, BAD_DATA or an
                UNKNOWN_<id> message log the raw bytes only.
            time_ns: simulation time in ns (MAVLink time_usec * 1000).
            peer: ``"bridge"`` or ``"gcs"``.
        """
        time_ns = int(time_ns)
        name = getattr(msg, "msgname", "")   # "" for pymavlink's BAD_DATA and UNKNOWN_<id>
        route = self._mav_routes.get((direction, peer, name))
        if route is None:
            route = self._mavlink_route(direction, peer, msg, name)
        if type(raw) is not bytes:
            raw = bytes(raw)
        seq = self._sequence
        self._sequence = seq + (1 if route[1] is None else 2)
        self._last_time_ns = time_ns
        if self._defer:
            self._queue(self._write_mavlink, (route, raw, msg, time_ns, seq))
            return
        self._write_mavlink(route, raw, msg, time_ns, seq)
        self._after_write()

    def _write_mavlink(self, route: tuple[int, int | None, _MavlinkType | None], raw: bytes,
                       msg: Any, time_ns: int, seq: int) -> None:
        """The raw frame with sequence number ``seq``, its decoded JSON (if any) with ``seq + 1``."""
        raw_channel, channel, mtype = route
        add = self._writer.add_message
        add(raw_channel, time_ns, raw, time_ns, seq & 0xFFFFFFFF)
        if channel is not None:
            add(channel, time_ns, encode_json(mtype.payload(msg, _frame_header(raw, msg))),
                time_ns, (seq + 1) & 0xFFFFFFFF)

    def _mavlink_route(self, direction: str, peer: str, msg: Any,
                       name: str) -> tuple[int, int | None, _MavlinkType | None]:
        """(raw channel, decoded channel, field cache) of a message name on one link, registered
        on first use; decoded channel None for frames logged raw only (those of no message,
        BAD_DATA, UNKNOWN_<id>: the latter are not cached, their names being unbounded)."""
        raw_channel = self._raw_channel(direction, peer)
        if not name or name == "BAD_DATA" or name.startswith("UNKNOWN_"):
            route: tuple[int, int | None, _MavlinkType | None] = (raw_channel, None, None)
            if name.startswith("UNKNOWN_"):
                return route
        else:
            route = (raw_channel, *self._mavlink_channel(direction, peer, msg))
        self._mav_routes[(direction, peer, name)] = route
        return route

    def topic(self, name: str, schema_name: str, payload: Mapping[str, Any], time_ns: int,
              *, schema: Mapping[str, Any] | None = None) -> None:
        """Log ``payload`` (a JSON object, SI units) on the internal topic ``name``.

        The channel is registered on the first call, with ``schema`` or, when None, a schema
        inferred from this first payload (:func:`infer_json_schema`); later payloads are not
        checked against it. ``time_ns`` is simulation time in ns.
        """
        channel = self._topic_channels.get(name)
        if channel is None:
            if not name.startswith("/"):
                raise ValueError(f"topic names are slash paths like /estimator/wind, got {name!r}")
            schema_id = self._schema_id(schema_name, schema if schema is not None
                                        else infer_json_schema(payload), name)
            channel = self._writer.register_channel(name, JSON_ENCODING, schema_id)
            self._topic_channels[name] = channel
        try:
            data = encode_json(payload)
        except TypeError as exc:
            raise TypeError(f"topic {name}: {exc}") from None
        self._add(channel, int(time_ns), data)
        if not self._defer:
            self._after_write()

    def truth(self, name: str, payload: Mapping[str, Any], time_ns: int, *,
              schema_name: str | None = None, schema: Mapping[str, Any] | None = None) -> None:
        """Log bridge truth on ``/truth/<name>`` (schema ``mpflight.truth.<name>`` by default).

        Truth is for evaluation only: the companion must never read it back for control.
        """
        name = name.strip("/")
        self.topic(f"/truth/{name}", schema_name or "mpflight.truth." + name.replace("/", "."),
                   payload, time_ns, schema=schema)

    def location(self, topic: str, lat_deg: float, lon_deg: float, alt_m: float, time_ns: int,
                 *, frame_id: str = "wgs84", covariance_enu_m2: list[float] | None = None,
                 covariance_type: int = 0,
                 color_rgba: tuple[float, float, float, float] | None = None) -> None:
        """Log a position as ``foxglove.LocationFix`` (degrees, altitude AMSL in m).

        ``covariance_enu_m2`` is the 3x3 East-North-Up covariance in row-major order (9 numbers,
        m^2) with ``covariance_type`` 0 unknown, 1 approximated, 2 diagonal known, 3 known.
        """
        time_ns = int(time_ns)
        payload: dict[str, Any] = {
            "timestamp": {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000},
            "frame_id": frame_id,
            "latitude": lat_deg,
            "longitude": lon_deg,
            "altitude": alt_m,
            "position_covariance": _ZERO_COVARIANCE if covariance_enu_m2 is None
            else [float(c) for c in covariance_enu_m2],
            "position_covariance_type": int(covariance_type),
        }
        if len(payload["position_covariance"]) != 9:
            raise ValueError(f"location {topic}: covariance_enu_m2 needs 9 numbers")
        if color_rgba is not None:
            payload["color"] = dict(zip("rgba", (float(c) for c in color_rgba)))
        self.topic(topic, LOCATION_FIX, payload, time_ns, schema=LOCATION_FIX_SCHEMA)

    def metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write a metadata record (values that are not strings are stored as compact JSON)."""
        self.drain()
        self._writer.add_metadata(name, _stringify(data, f"metadata {name!r}"))

    def attach(self, name: str, data: bytes | str, media_type: str, time_ns: int | None = None) -> None:
        """Attach a file (e.g. the mission), stamped with ``time_ns`` or the last message's time."""
        if isinstance(data, str):
            data = data.encode()
        stamp = self._last_time_ns if time_ns is None else int(time_ns)
        self.drain()
        self._writer.add_attachment(create_time=0, log_time=stamp, name=name,
                                    media_type=media_type, data=bytes(data))

    def flush(self) -> None:
        """Close the open chunk and push everything to the OS (survives SIGKILL, not power loss)."""
        self._write_pending()
        self._writer.flush()
        self._flushed = self._sequence
        self._last_flush = self._clock()
        if self._on_flush is not None:
            self._on_flush(self._flushed)

    def close(self) -> None:
        """Write the summary section (indexes, statistics) and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.drain()
        self._writer.finish()
        self._file.close()
        self._flushed = self._sequence

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
