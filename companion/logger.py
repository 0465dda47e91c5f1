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
- messages are stored in the order of the calls (the companion's processing order), so file order
  restores the exact processing order even among equal log times. The MCAP writer is
  foxglove-sdk's native one (:class:`FoxgloveMcapWriter`, the default; it numbers ``sequence``
  per channel) or the ``mcap`` package's pure-Python one (:class:`PythonMcapWriter`, kept for
  comparison; it writes a global ``sequence``); ``companion.logread`` numbers the messages by
  their file order either way (``LogMessage.sequence`` = 0, 1, 2, ... over all topics).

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
import logging
import os
import time
from collections.abc import Callable, Mapping
from importlib import metadata as importlib_metadata
from typing import Any, Protocol

import orjson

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

COMPRESSIONS = ("zstd", "lz4", "none")
#: zstd level of the foxglove writer's chunks: level 1 costs about a quarter less CPU a message
#: than zstd's default 3 and compresses the log's JSON as well (docs/log.md)
ZSTD_LEVEL = 1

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
#: MCAP times are unsigned 64-bit nanoseconds
MAX_TIME_NS = 2**64 - 1


def _bad_time(what: str, time_ns: int) -> ValueError:
    return ValueError(f"{what}: time {time_ns} ns is outside MCAP's 0..2**64-1 ns")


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
    """(system id, component id, sequence) of a frame that is not a whole MAVLink 2 one (those
    :func:`_payload_builder`'s function reads itself): a MAVLink 1 frame's bytes, else the
    parsed header."""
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
    for dist in ("pymavlink", "foxglove-sdk", "mcap", "numpy", "scipy", "jsbsim", "piqp", "daqp"):
        try:
            versions[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            versions[dist] = "not installed"
    return versions


def _payload_builder(names: tuple[str, ...]) -> Callable[[Any, bytes], dict[str, Any]]:
    """``f(msg, raw)`` -> the decoded-JSON dict of a message type with fields ``names`` and the
    :data:`HEADER_FIELDS` of the frame ``raw`` (read from a MAVLink 2 frame's bytes directly,
    else by :func:`_frame_header`), compiled once per type into one function with dict displays
    (as ``dataclasses`` compiles its ``__init__``): half the cost of zipping the keys with an
    attrgetter's values, on every MAVLink message logged. The names are pymavlink's field
    names, checked to be identifiers."""
    bad = [n for n in names if not n.isidentifier() or keyword.iskeyword(n) or n.startswith("_")]
    if bad:
        raise ValueError(f"not a MAVLink field name: {bad}")
    fields = "".join(f"{name!r}: m.{name}, " for name in names)

    def display(header: tuple[str, str, str]) -> str:
        return "{" + fields + ", ".join(f"{n!r}: {v}" for n, v in zip(HEADER_FIELDS, header)) + "}"
    source = (f"def payload(m, r):\n"
              f"    if len(r) >= 7 and r[0] == 0xFD:\n"
              f"        return {display(('r[5]', 'r[6]', 'r[4]'))}\n"
              f"    h = frame_header(r, m)\n"
              f"    return {display(('h[0]', 'h[1]', 'h[2]'))}\n")
    scope: dict[str, Any] = {"frame_header": _frame_header}
    exec(source, scope)  # noqa: S102 - names checked above
    return scope["payload"]


class _MavlinkType:
    """What the log caches per MAVLink message name: the payload builder and the schema id."""

    __slots__ = ("payload", "schema_id")

    def __init__(self, msg_cls: type, schema_id: Any):
        self.payload = _payload_builder(tuple(msg_cls.fieldnames))
        self.schema_id = schema_id


# ------------------------------------------------------------------------------ MCAP writers
#: ``emit(data, log_time_ns)``: writes one message on one channel (publish time = log time)
Emit = Callable[[bytes, int], None]


class McapSink(Protocol):
    """What :class:`FlightLog` needs of an MCAP writer; messages are written in call order."""

    def schema(self, name: str, encoding: str, data: bytes) -> Any: ...
    def channel(self, topic: str, encoding: str, schema: Any, metadata: dict[str, str]) -> Emit: ...
    def metadata(self, name: str, data: dict[str, str]) -> None: ...
    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None: ...
    def flush(self) -> None: ...
    def close(self) -> None: ...


class _SameTopicFilter(logging.Filter):
    """Drops foxglove-sdk's warning about a second channel on a topic: the log has one channel per
    MAVLink peer on each MAVLink topic on purpose (docs/topics.md), which MCAP allows."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "already exists in this context" not in record.getMessage()


logging.getLogger("foxglove.context").addFilter(_SameTopicFilter())


class FoxgloveMcapWriter:
    """foxglove-sdk's native (Rust) MCAP writer, one ``foxglove.Context`` per file.

    Each message costs about a third of the ``mcap`` package's ``Writer.add_message`` (docs/log.md).
    Its ``sequence`` field is a per-channel counter set by the SDK (readers use file order).
    Compression runs in the calling thread (``compression_threads=0``), so the cost is where the
    write is and no thread competes with the simulation for a core.
    """

    def __init__(self, path: str, *, chunk_size: int, compression: str):
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        codec = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[compression]
        options = MCAPWriteOptions(compression=codec, profile="", chunk_size=chunk_size,
                                   compression_threads=0,
                                   compression_level=ZSTD_LEVEL if compression == "zstd" else 0)
        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._writer = foxglove.open_mcap(path, allow_overwrite=True, context=self._context,
                                          writer_options=options)
        self._channels: list[Any] = []
        self._server: Any = None

    def schema(self, name: str, encoding: str, data: bytes) -> Any:
        return self._foxglove.Schema(name=name, encoding=encoding, data=data)

    def channel(self, topic: str, encoding: str, schema: Any, metadata: dict[str, str]) -> Emit:
        # the Context's own channel factory (what foxglove.Channel(context=...) calls): the public
        # Channel refuses a schemaless channel that is not JSON, as /mavlink/*/raw is
        channel = self._context._create_channel(topic, message_encoding=encoding, schema=schema,
                                                metadata=metadata or None)
        self._channels.append(channel)
        return channel.log   # the native log(bytes, log_time)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.write_metadata(name, data)

    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        self._writer.attach(log_time=log_time_ns, create_time=0, name=name, media_type=media_type,
                            data=data)

    def flush(self) -> None:
        self._writer.flush()

    def serve(self, host: str, port: int) -> int:
        """Also stream every channel of this file live over the Foxglove WebSocket protocol, on
        ``host:port`` (0: any free port); returns the port. Foxglove app: "Open connection",
        ``ws://host:port``. Only channels a client subscribes to are sent."""
        try:
            self._server = self._foxglove.start_server(name="mpflight", host=host, port=port,
                                                       context=self._context)
        except RuntimeError as exc:      # foxglove-sdk's error for a port it cannot bind
            raise OSError(f"Foxglove live view on {host}:{port}: {exc}") from None
        return self._server.port

    def close(self) -> None:
        self._writer.close()
        for channel in self._channels:
            channel.close()
        if self._server is not None:
            self._server.stop()


class PythonMcapWriter:
    """The ``mcap`` package's pure-Python ``Writer`` (the log's writer before foxglove-sdk; kept
    for the comparison of ``benchmarks/logger_bench.py``). Messages carry ``sequence`` 0: readers
    use the file order (docs/topics.md)."""

    def __init__(self, path: str, *, chunk_size: int, compression: str):
        from mcap.writer import CompressionType, Writer

        codec = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE}[compression]
        self._file = open(path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=codec)
        self._writer.start(profile="", library=f"mpflight logger {LOG_FORMAT_VERSION}")

    def schema(self, name: str, encoding: str, data: bytes) -> Any:
        return self._writer.register_schema(name, encoding, data)

    def channel(self, topic: str, encoding: str, schema: Any, metadata: dict[str, str]) -> Emit:
        channel_id = self._writer.register_channel(topic, encoding, schema or 0, metadata)
        add = self._writer.add_message
        return lambda data, time_ns: add(channel_id, time_ns, data, time_ns, 0)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        self._writer.add_attachment(create_time=0, log_time=log_time_ns, name=name,
                                    media_type=media_type, data=data)

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


#: the MCAP writers a FlightLog can use, by name (``writer=``)
WRITERS: dict[str, Callable[..., McapSink]] = {"foxglove": FoxgloveMcapWriter,
                                               "mcap": PythonMcapWriter}


# ---------------------------------------------------------------------------------- the log
#: ``write(raw, msg, time_ns)`` of one (direction, peer, message name): the raw frame, then its
#: decoded JSON (frames logged raw only: the raw frame alone); and the MCAP messages it writes
Write = Callable[[bytes, Any, int], None]
_Route = tuple[Write, int]


_dumps = orjson.dumps
_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def _route_writer(raw_channel: Emit, channel: Emit | None, mtype: _MavlinkType | None) -> Write:
    """The ``write(raw, msg, time_ns)`` of a route (one closure: a logged MAVLink message costs
    one Python call besides the payload builder and the two MCAP writes)."""
    if channel is None:
        def write_raw(raw: bytes, msg: Any, time_ns: int) -> None:
            raw_channel(raw, time_ns)
        return write_raw
    payload = mtype.payload

    def write(raw: bytes, msg: Any, time_ns: int) -> None:
        raw_channel(raw, time_ns)
        fields = payload(msg, raw)
        try:   # encode_json's call, inlined on this path (every MAVLink message)
            data = _dumps(fields, default=_json_default, option=_NUMPY)
        except orjson.JSONEncodeError:
            data = encode_json(fields)   # raises its clear TypeError
        channel(data, time_ns)
    return write


def _emit(channel: Emit, data: bytes, time_ns: int) -> None:
    """A queued write of an encoded message (the pending entries' common shape)."""
    channel(data, time_ns)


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
        writer: the MCAP writer, a key of :data:`WRITERS`: ``"foxglove"`` (foxglove-sdk's native
            writer, the default) or ``"mcap"`` (the ``mcap`` package's Python writer).
        defer: queue the writes (the MAVLink messages' JSON encoding and every MCAP write) until
            :meth:`drain`, so a caller can answer first and log after: the companion process
            sends its answer to the bridge, then drains while the bridge steps its physics.
            Times, order and errors in the arguments are fixed at the call;
            at most ``MAX_PENDING`` writes wait (more drain at once), and :meth:`flush`,
            :meth:`metadata`, :meth:`attach` and :meth:`close` drain first.
        live: (host, port) to serve the log live to Foxglove over WebSocket as it is written
            (port 0: any free port; the port bound is :attr:`live_port`); foxglove writer only.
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
        writer: str = "foxglove",
        live: tuple[str, int] | None = None,
    ):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, got {compression!r}")
        if writer not in WRITERS:
            raise ValueError(f"writer must be one of {sorted(WRITERS)}, got {writer!r}")
        self.path = str(path)
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        if live is not None and writer != "foxglove":
            raise ValueError("a live view (live=) needs the foxglove writer")
        self._sink = WRITERS[writer](self.path, chunk_size=chunk_size, compression=compression)
        #: the port the live Foxglove view listens on (None: no live view)
        self.live_port = None if live is None else self._sink.serve(*live)
        self._schemas: dict[str, tuple[Any, bytes]] = {}
        self._raw_channels: dict[tuple[str, str], Emit] = {}
        self._mav_types: dict[str, _MavlinkType] = {}
        self._mav_channels: dict[tuple[str, str, str], Emit] = {}
        self._mav_routes: dict[tuple[str, str, str], _Route] = {}
        self._topic_channels: dict[str, Emit] = {}
        self._sequence = 0
        self._last_time_ns = 0
        self._flushed = 0
        self._flush_interval = flush_interval_s
        self._on_flush = on_flush
        self._clock = clock
        self._last_flush = clock()
        self._closed = False
        self._defer = defer
        #: deferred writes ``(fn, a, b, time_ns)``, carried out as ``fn(a, b, time_ns)``
        self._pending: list[tuple[Callable[[Any, Any, int], None], Any, Any, int]] = []
        self._truth_topics: dict[str, tuple[str, str]] = {}
        self.metadata(RUN_METADATA, metadata)
        self.metadata(VERSIONS_METADATA, software_versions())
        self._sink.flush()   # header and metadata survive even a kill before the first chunk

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
    def _schema_id(self, name: str, schema: Mapping[str, Any], topic: str) -> Any:
        data = _schema_bytes(schema)
        known = self._schemas.get(name)
        if known is not None:
            if known[1] != data:
                raise ValueError(f"topic {topic}: schema {name!r} is already registered with a "
                                 "different definition; use another schema name")
            return known[0]
        if schema.get("type") != "object":
            raise ValueError(f"topic {topic}: schema {name!r} must describe a JSON object")
        schema_id = self._sink.schema(name, SCHEMA_ENCODING, data)
        self._schemas[name] = (schema_id, data)
        return schema_id

    def _raw_channel(self, direction: str, peer: str) -> Emit:
        key = (direction, peer)
        channel = self._raw_channels.get(key)
        if channel is None:
            if direction not in DIRECTIONS or peer not in PEERS:
                raise ValueError(f"mavlink: direction must be one of {DIRECTIONS} and peer one of "
                                 f"{PEERS}, got direction={direction!r} peer={peer!r}")
            channel = self._sink.channel(RAW_TOPIC.format(direction=direction), RAW_ENCODING, None,
                                         {"direction": direction, "peer": peer})
            self._raw_channels[key] = channel
        return channel

    def _mavlink_channel(self, direction: str, peer: str, msg: Any) -> tuple[Emit, _MavlinkType]:
        name = msg.msgname
        topic = DECODED_TOPIC.format(direction=direction, name=name)
        mtype = self._mav_types.get(name)
        if mtype is None:
            schema_id = self._schema_id(f"mavlink.{name}", mavlink_json_schema(type(msg)), topic)
            mtype = self._mav_types[name] = _MavlinkType(type(msg), schema_id)
        key = (direction, peer, name)
        channel = self._mav_channels.get(key)
        if channel is None:
            channel = self._sink.channel(topic, JSON_ENCODING, mtype.schema_id,
                                         {"direction": direction, "peer": peer})
            self._mav_channels[key] = channel
        return channel, mtype

    # -- writing
    def drain(self) -> None:
        """Carry out the queued writes (``defer``), in call order; then flush if due."""
        if self._pending:
            self._write_pending()
            self._after_write()

    def _write_pending(self) -> None:
        pending, self._pending = self._pending, []
        for write, a, b, time_ns in pending:
            write(a, b, time_ns)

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
        if not 0 <= time_ns <= MAX_TIME_NS:
            raise _bad_time(f"mavlink {direction} from/to {peer}", time_ns)
        name = getattr(msg, "msgname", "")   # "" for pymavlink's BAD_DATA and UNKNOWN_<id>
        route = self._mav_routes.get((direction, peer, name))
        if route is None:
            route = self._mavlink_route(direction, peer, msg, name)
        if type(raw) is not bytes:
            raw = bytes(raw)
        self._write(route[0], raw, msg, time_ns, route[1])

    def _write(self, write: Callable, a: Any, b: Any, time_ns: int, count: int) -> None:
        """``write(a, b, time_ns)`` (``count`` MCAP messages) now, or queued when deferred."""
        self._sequence += count
        self._last_time_ns = time_ns
        if self._defer:
            pending = self._pending
            pending.append((write, a, b, time_ns))
            if len(pending) >= MAX_PENDING:
                self.drain()
        else:
            write(a, b, time_ns)
            self._after_write()

    def _mavlink_route(self, direction: str, peer: str, msg: Any, name: str) -> _Route:
        """(writer, MCAP messages a call writes) of a message name on one link, registered on
        first use (:func:`_route_writer`); raw only for frames of no message, BAD_DATA and
        UNKNOWN_<id> (the latter not cached, their names being unbounded)."""
        raw_channel = self._raw_channel(direction, peer)
        if not name or name == "BAD_DATA" or name.startswith("UNKNOWN_"):
            route: _Route = (_route_writer(raw_channel, None, None), 1)
            if name.startswith("UNKNOWN_"):
                return route
        else:
            route = (_route_writer(raw_channel, *self._mavlink_channel(direction, peer, msg)), 2)
        self._mav_routes[(direction, peer, name)] = route
        return route

    def topic(self, name: str, schema_name: str, payload: Mapping[str, Any], time_ns: int,
              *, schema: Mapping[str, Any] | None = None) -> None:
        """Log ``payload`` (a JSON object, SI units) on the internal topic ``name``.

        The channel is registered on the first call, with ``schema`` or, when None, a schema
        inferred from this first payload (:func:`infer_json_schema`); later payloads are not
        checked against it. ``time_ns`` is simulation time in ns.
        """
        try:   # encode_json's call, inlined (about 230 internal messages a simulated second)
            data = _dumps(payload, default=_json_default, option=_NUMPY)
        except orjson.JSONEncodeError:
            try:
                data = encode_json(payload)   # raises its clear TypeError
            except TypeError as exc:
                raise TypeError(f"topic {name}: {exc}") from None
        time_ns = int(time_ns)
        if not 0 <= time_ns <= MAX_TIME_NS:
            raise _bad_time(f"topic {name}", time_ns)
        channel = self._topic_channels.get(name)   # registered only for a message it can take
        if channel is None:
            if not name.startswith("/"):
                raise ValueError(f"topic names are slash paths like /estimator/wind, got {name!r}")
            schema_id = self._schema_id(schema_name, schema if schema is not None
                                        else infer_json_schema(payload), name)
            channel = self._sink.channel(name, JSON_ENCODING, schema_id, {})
            self._topic_channels[name] = channel
        self._write(_emit, channel, data, time_ns, 1)

    def truth(self, name: str, payload: Mapping[str, Any], time_ns: int, *,
              schema_name: str | None = None, schema: Mapping[str, Any] | None = None) -> None:
        """Log bridge truth on ``/truth/<name>`` (schema ``mpflight.truth.<name>`` by default).

        Truth is for evaluation only: the companion must never read it back for control.
        """
        names = self._truth_topics.get(name)
        if names is None:
            bare = name.strip("/")
            names = self._truth_topics[name] = (f"/truth/{bare}",
                                                "mpflight.truth." + bare.replace("/", "."))
        self.topic(names[0], schema_name or names[1], payload, time_ns, schema=schema)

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
        """Write a metadata record (values that are not strings are stored as compact JSON); a
        record with no entries is not written (foxglove-sdk skips one: so do both writers)."""
        record = _stringify(data, f"metadata {name!r}")
        self.drain()
        if record:
            self._sink.metadata(name, record)

    def attach(self, name: str, data: bytes | str, media_type: str, time_ns: int | None = None) -> None:
        """Attach a file (e.g. the mission), stamped with ``time_ns`` or the last message's time."""
        if isinstance(data, str):
            data = data.encode()
        stamp = self._last_time_ns if time_ns is None else int(time_ns)
        if not 0 <= stamp <= MAX_TIME_NS:
            raise _bad_time(f"attachment {name}", stamp)
        self.drain()
        self._sink.attach(name, media_type, bytes(data), stamp)

    def flush(self) -> None:
        """Close the open chunk and push everything to the OS (survives SIGKILL, not power loss)."""
        self._write_pending()
        self._sink.flush()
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
        self._sink.close()
        self._flushed = self._sequence

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
