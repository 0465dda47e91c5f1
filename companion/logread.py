"""Read MCAP flight logs, complete or damaged, and recover damaged ones.

A complete log (its writer called ``close()``) ends with a summary section: it is read through
its index (``mcap.reader.make_reader``). A log whose writer was killed has no summary: it is read
with the mcap streaming reader over every complete top-level record, stopping at the first
truncated or corrupt one (a chunk counts only when it is whole and its CRC matches), and
:class:`LogInfo` says how much was recovered (messages, topics, last log time, bytes used of the
file size). Messages come in file order, which is the writer's processing order (see
``companion.logger``, whose topics are documented in ``docs/topics.md``), and are numbered in it:
``LogMessage.sequence`` is a message's position among all the file's messages (0, 1, 2, ...),
whatever the MCAP ``sequence`` field holds (foxglove-sdk's writer numbers it per channel, the
``mcap`` package's as the logger told it: the same global position).

``recover(in_path, out_path)`` rewrites what is readable into a complete indexed log with the same
schemas, channels, messages (times kept, ``sequence`` = file position), metadata and attachments, plus a
``recovery`` metadata record saying what was recovered from where.
"""
from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import orjson
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import (Attachment, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
                          Metadata, Schema)
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECOVERY_METADATA = "recovery"

#: what a truncated or corrupt record can raise inside the mcap reader and the decompressors
_DAMAGE = (McapError, struct.error, ValueError, RuntimeError, EOFError, zstandard.ZstdError)


class LogReadError(Exception):
    """A log cannot be read; the message names the file."""


@dataclass(frozen=True)
class LogMessage:
    """One message of a log: topic, simulation times in ns, its position in the file's message
    order (``sequence``: 0, 1, 2, ... over all topics, the writer's processing order) and the
    bytes."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    channel: Channel
    schema: Schema | None

    @property
    def peer(self) -> str | None:
        """``bridge`` or ``gcs`` for MAVLink topics (channel metadata), else None."""
        return self.channel.metadata.get("peer")

    @property
    def direction(self) -> str | None:
        """``in`` or ``out`` for MAVLink topics (channel metadata), else None."""
        return self.channel.metadata.get("direction")

    def json(self) -> Any:
        """The decoded JSON payload (a ValueError for a topic that is not JSON)."""
        if self.channel.message_encoding != "json":
            raise ValueError(f"topic {self.topic} is {self.channel.message_encoding!r}, not JSON")
        return orjson.loads(self.data)


@dataclass
class LogInfo:
    """What a log holds, and for a damaged log how much of it was recovered."""

    path: str
    file_size: int
    damaged: bool                 # the writer did not finish: no footer at the end
    indexed: bool                 # read through the summary section
    message_count: int
    topic_counts: dict[str, int]
    topic_types: dict[str, tuple[str, str]]   # topic -> (message encoding, schema name)
    start_time_ns: int | None
    end_time_ns: int | None
    bytes_used: int               # file size when indexed; else the end of the last intact record
    chunk_count: int
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[tuple[str, str, int]] = field(default_factory=list)  # name, media type, size
    damage: str | None = None     # what stopped the streaming reader, for a damaged log

    @property
    def duration_s(self) -> float:
        """Simulated seconds from the first to the last message."""
        if self.start_time_ns is None or self.end_time_ns is None:
            return 0.0
        return (self.end_time_ns - self.start_time_ns) * 1e-9


class _DataSection:
    """The data-section records of an MCAP file in file order, up to the first damaged record.

    Yields Header, Schema, Channel, Message, Metadata and Attachment records (a chunk's records
    only once the whole chunk was read and its CRC checked). After iteration, ``bytes_used`` is
    the end offset of the last intact record, ``finished`` tells whether DataEnd or the footer
    was reached, ``damage`` what stopped the reader otherwise.
    """

    _WANTED = (Header, Schema, Channel, Message, Metadata, Attachment)

    def __init__(self, path: str):
        self.path = path
        self.bytes_used = 0
        self.finished = False
        self.damage: str | None = None

    def __iter__(self) -> Iterator[Any]:
        with open(self.path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            records = StreamReader(f, emit_chunks=True, record_size_limit=size).records
            while True:
                try:
                    record = next(records)
                    inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else None
                except StopIteration:
                    self.finished = True
                    return
                except _DAMAGE as exc:
                    self.damage = f"truncated or corrupt record after byte {self.bytes_used} ({exc})"[:300]
                    return
                self.bytes_used = f.tell()
                if inner is not None:
                    yield from inner
                elif isinstance(record, (DataEnd, Footer)):
                    self.finished = True
                    return
                elif isinstance(record, self._WANTED):
                    yield record


class _Tally:
    """Counts what a streaming pass over a data section holds, into a :class:`LogInfo`."""

    def __init__(self, path: str, size: int):
        self.path, self.size = path, size
        self.section = _DataSection(path)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[str, int] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.attachments: list[tuple[str, str, int]] = []
        self.n = 0
        self.start: int | None = None
        self.end: int | None = None

    def add(self, record: Any) -> None:
        if isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None:
                return
            self.n += 1
            self.counts[channel.topic] = self.counts.get(channel.topic, 0) + 1
            self.start = record.log_time if self.start is None else min(self.start, record.log_time)
            self.end = record.log_time if self.end is None else max(self.end, record.log_time)
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Metadata):
            self.metadata.append((record.name, dict(record.metadata)))
        elif isinstance(record, Attachment):
            self.attachments.append((record.name, record.media_type, len(record.data)))

    def info(self) -> LogInfo:
        section = self.section
        return LogInfo(
            path=self.path, file_size=self.size, damaged=not section.finished, indexed=False,
            message_count=self.n, topic_counts=dict(sorted(self.counts.items())),
            topic_types=_topic_types(self.channels.values(), self.schemas),
            start_time_ns=self.start, end_time_ns=self.end, bytes_used=section.bytes_used,
            chunk_count=-1, metadata=self.metadata, attachments=self.attachments,
            damage=section.damage,
        )


def _topic_types(channels: Iterable[Channel], schemas: dict[int, Schema]) -> dict[str, tuple[str, str]]:
    """topic -> (message encoding, schema name or "")."""
    return {ch.topic: (ch.message_encoding, schemas[ch.schema_id].name if ch.schema_id in schemas else "")
            for ch in channels}


def _ends_with_magic(path: str, size: int) -> bool:
    if size < 2 * len(MCAP_MAGIC):
        return False
    with open(path, "rb") as f:
        f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        return f.read() == MCAP_MAGIC


class FlightLogReader:
    """A flight log opened for reading, complete or damaged (see the module docstring)."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = str(path)
        try:
            size = os.path.getsize(self.path)
            with open(self.path, "rb") as f:
                head = f.read(len(MCAP_MAGIC))
        except OSError as exc:
            raise LogReadError(f"{self.path}: cannot read: {exc.strerror}") from None
        if size == 0:
            raise LogReadError(f"{self.path}: empty file (its writer wrote nothing to disk)")
        if head != MCAP_MAGIC:
            raise LogReadError(f"{self.path}: not an MCAP file (it does not start with the MCAP magic)")
        self._size = size
        self._summary = self._read_summary() if _ends_with_magic(self.path, size) else None
        self.info = self._info_from_summary() if self._summary is not None else self._info_from_scan()

    # -- opening
    def _read_summary(self) -> Summary | None:
        try:
            with open(self.path, "rb") as f:
                return make_reader(f).get_summary()
        except _DAMAGE:
            return None

    def _info_from_summary(self) -> LogInfo:
        summary = self._summary
        assert summary is not None
        stats = summary.statistics
        if stats is None or (stats.message_count and not summary.chunk_indexes):
            self._summary = None   # unchunked or without statistics: read it by streaming
            return self._info_from_scan()
        counts: dict[str, int] = {}
        for channel_id, n in stats.channel_message_counts.items():
            topic = summary.channels[channel_id].topic
            counts[topic] = counts.get(topic, 0) + n
        with open(self.path, "rb") as f:
            metadata = [(m.name, dict(m.metadata)) for m in make_reader(f).iter_metadata()]
        empty = stats.message_count == 0
        return LogInfo(
            path=self.path, file_size=self._size, damaged=False, indexed=True,
            message_count=stats.message_count, topic_counts=dict(sorted(counts.items())),
            topic_types=_topic_types(summary.channels.values(), summary.schemas),
            start_time_ns=None if empty else stats.message_start_time,
            end_time_ns=None if empty else stats.message_end_time,
            bytes_used=self._size, chunk_count=stats.chunk_count, metadata=metadata,
            attachments=[(a.name, a.media_type, a.data_size) for a in summary.attachment_indexes],
        )

    def _info_from_scan(self) -> LogInfo:
        tally = _Tally(self.path, self._size)
        for record in tally.section:
            tally.add(record)
        return tally.info()

    # -- reading
    def _check_topics(self, topics: Iterable[str] | str | None) -> set[str] | None:
        if topics is None:
            return None
        wanted = {topics} if isinstance(topics, str) else set(topics)
        unknown = sorted(wanted - set(self.info.topic_types))
        if unknown:
            raise LogReadError(f"{self.path}: unknown topic {', '.join(unknown)}; the log has: "
                               + ", ".join(sorted(self.info.topic_types)))
        return wanted

    def messages(self, topics: Iterable[str] | str | None = None) -> Iterator[LogMessage]:
        """Messages of ``topics`` (all when None) in file order (= the writer's order).

        An unknown topic is a LogReadError (raised at once) that lists the log's topics.
        """
        wanted = self._check_topics(topics)
        if self._summary is not None:
            return self._indexed_messages(wanted)
        return self._streamed_messages(wanted)

    def _indexed_messages(self, wanted: set[str] | None) -> Iterator[LogMessage]:
        summary = self._summary
        assert summary is not None
        channels = {cid: ch for cid, ch in summary.channels.items() if wanted is None or ch.topic in wanted}
        position = 0
        with open(self.path, "rb") as f:
            for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                skipped = _indexed_count(index)
                if skipped is not None and not channels.keys() & index.message_index_offsets.keys():
                    position += skipped
                    continue
                if skipped is not None and wanted is not None:
                    yield from self._chunk_by_index(f, index, channels, position, skipped)
                    position += skipped
                    continue
                for message in self._chunk_parsed(f, index, channels, position):
                    if message is None:
                        position += 1
                    else:
                        position = message.sequence + 1
                        yield message

    def _chunk_records(self, f, index: ChunkIndex) -> list:
        """Every record of the chunk of ``index``, its CRC checked."""
        f.seek(index.chunk_start_offset + 1 + 8)   # opcode and record length
        try:
            return breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
        except _DAMAGE as exc:
            raise self._corrupt(index, exc) from None

    def _corrupt(self, index: ChunkIndex, exc: Exception) -> LogReadError:
        return LogReadError(f"{self.path}: the chunk at byte {index.chunk_start_offset} is "
                            f"corrupt ({exc}); 'mpflight log recover' keeps what precedes it")

    def _chunk_by_index(self, f, index: ChunkIndex, channels: dict[int, Channel],
                        first: int, count: int) -> Iterator[LogMessage]:
        """The messages of ``channels`` in the chunk of ``index`` (whose first message is the
        file's ``first``), read at the offsets its message indexes give: the chunk is
        decompressed and CRC-checked whole, but only the wanted messages are parsed (a flight's
        metrics want a quarter of them). Falls back to parsing every record when the indexes
        do not match the chunk (not ``count`` messages, an offset not at such a message)."""
        try:
            offsets = self._message_index(f, index)
            f.seek(index.chunk_start_offset + 1 + 8)
            stream, size = get_chunk_data_stream(Chunk.read(ReadDataStream(f)), validate_crc=True)
            data = stream.read(size)
        except _DAMAGE as exc:
            raise self._corrupt(index, exc) from None
        every = sorted(o for offs in offsets.values() for o in offs)
        if len(every) != count:
            yield from filter(None, self._chunk_parsed(f, index, channels, first))
            return
        rank = {o: k for k, o in enumerate(every)}
        wanted = sorted((o, cid) for cid in channels.keys() & offsets.keys() for o in offsets[cid])
        out = []
        for offset, cid in wanted:
            if offset + _MESSAGE_HEAD > len(data) or data[offset] != _OP_MESSAGE:
                break
            length, channel_id, _, log_time, publish_time = _MESSAGE.unpack_from(data, offset + 1)
            end = offset + 9 + length
            if channel_id != cid or end > len(data) or length < _MESSAGE_HEAD - 9:
                break
            channel = channels[cid]
            out.append(LogMessage(topic=channel.topic, log_time_ns=log_time,
                                  publish_time_ns=publish_time, sequence=first + rank[offset],
                                  data=data[offset + _MESSAGE_HEAD:end], channel=channel,
                                  schema=self._summary.schemas.get(channel.schema_id)))
        else:
            yield from out
            return
        yield from filter(None, self._chunk_parsed(f, index, channels, first))  # no match

    def _chunk_parsed(self, f, index: ChunkIndex, channels: dict[int, Channel],
                      first: int) -> Iterator[LogMessage | None]:
        """Every message of the chunk of ``index`` in order, parsed from all its records:
        a LogMessage for one of ``channels``, None for another (numbered from ``first``)."""
        position = first
        for record in self._chunk_records(f, index):
            if isinstance(record, Message):
                yield _log_message(record, channels[record.channel_id], self._summary.schemas,
                                   position) if record.channel_id in channels else None
                position += 1

    @staticmethod
    def _message_index(f, index: ChunkIndex) -> dict[int, list[int]]:
        """channel id -> the offsets of its messages in the chunk's records (its message
        index records, which follow the chunk)."""
        f.seek(min(index.message_index_offsets.values()))
        block = f.read(index.message_index_length)
        offsets: dict[int, list[int]] = {}
        i = 0
        while i + 9 <= len(block):
            opcode, length = block[i], _U64.unpack_from(block, i + 1)[0]
            if opcode == _OP_MESSAGE_INDEX:
                cid, n = _INDEX_HEAD.unpack_from(block, i + 9)
                start = i + 9 + _INDEX_HEAD.size
                offsets[cid] = [o for _, o in _ENTRY.iter_unpack(block[start:start + n])]
            i += 9 + length
        return offsets

    def _streamed_messages(self, wanted: set[str] | None) -> Iterator[LogMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        position = 0
        for record in _DataSection(self.path):
            if isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is not None and (wanted is None or channel.topic in wanted):
                    yield _log_message(record, channel, schemas, position)
                position += 1
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Schema):
                schemas[record.id] = record

    def json_messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(log_time_ns, decoded payload) of a JSON topic."""
        for message in self.messages([topic]):
            yield message.log_time_ns, message.json()

    def mavlink_frames(self, direction: str = "in") -> Iterator[tuple[int, str | None, bytes]]:
        """(log_time_ns, peer, raw frame) of every logged MAVLink frame of ``direction``, in order.

        This is what replay feeds back: the exact bytes the companion saw, in its order.
        """
        topic = f"/mavlink/{direction}/raw"
        if topic not in self.info.topic_types:
            return
        for message in self.messages([topic]):
            yield message.log_time_ns, message.peer, message.data

    def metadata(self) -> list[tuple[str, dict[str, str]]]:
        """(name, data) of every readable metadata record, in file order."""
        return list(self.info.metadata)

    def attachments(self) -> list[Attachment]:
        """Every readable attachment (with its data)."""
        if self._summary is not None:
            with open(self.path, "rb") as f:
                return list(make_reader(f).iter_attachments())
        return [r for r in _DataSection(self.path) if isinstance(r, Attachment)]


def _log_message(record: Message, channel: Channel, schemas: dict[int, Schema],
                 position: int) -> LogMessage:
    return LogMessage(topic=channel.topic, log_time_ns=record.log_time,
                      publish_time_ns=record.publish_time, sequence=position,
                      data=record.data, channel=channel, schema=schemas.get(channel.schema_id))


_OP_MESSAGE, _OP_MESSAGE_INDEX = 0x05, 0x07
_U64 = struct.Struct("<Q")
#: a Message record's opcode, length, channel id, sequence, log time, publish time
_MESSAGE = struct.Struct("<QHIQQ")
_MESSAGE_HEAD = 1 + _MESSAGE.size
#: a MessageIndex record's channel id and entries' byte length; an entry: log time, offset
_INDEX_HEAD = struct.Struct("<HI")
_ENTRY = struct.Struct("<QQ")

#: bytes of a MessageIndex record besides its entries: opcode, record length, channel id, the
#: entries' byte length; each entry (log time, offset) is 16 bytes
_MESSAGE_INDEX_OVERHEAD = 1 + 8 + _INDEX_HEAD.size
_MESSAGE_INDEX_ENTRY = _ENTRY.size


def _indexed_count(index: ChunkIndex) -> int | None:
    """Messages in the chunk of ``index``, from the length of its message indexes (which hold
    one entry per message); None when it has none (then the chunk must be read to count)."""
    channels = len(index.message_index_offsets)
    if not channels:
        return None
    entries, rest = divmod(index.message_index_length - _MESSAGE_INDEX_OVERHEAD * channels,
                           _MESSAGE_INDEX_ENTRY)
    return entries if rest == 0 and entries >= 0 else None


def open_log(path: str | os.PathLike[str]) -> FlightLogReader:
    """Open a flight log for reading (complete or damaged); LogReadError names the file."""
    return FlightLogReader(path)


def _chunk_compression(path: str) -> CompressionType:
    """The compression of the first chunk of ``path`` (zstd when there is none)."""
    by_name = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    return by_name.get(record.compression, CompressionType.ZSTD)
    except _DAMAGE:
        pass
    return CompressionType.ZSTD


def recover(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
            *, chunk_size: int = 1024 * 1024) -> LogInfo:
    """Rewrite the readable part of ``in_path`` into a complete, indexed log at ``out_path``.

    Keeps schemas, channels (with their metadata), messages (log and publish times; MCAP
    ``sequence`` set to the message's file position, as :class:`LogMessage` numbers it), metadata
    and attachments, in file order, with the input's chunk compression; adds a
    ``recovery`` metadata record. Reads by streaming even when the input has a summary (so a
    corrupt chunk in an indexed log ends the copy there). Returns what was copied, as the
    :class:`LogInfo` of the input (``damaged`` when the copy stopped before the data's end).
    """
    in_path, out_path = FlightLogReader(in_path).path, str(out_path)
    if os.path.abspath(in_path) == os.path.abspath(out_path):
        raise LogReadError(f"{out_path}: recover needs an output file other than its input")
    writer = Writer(out_path, chunk_size=chunk_size, compression=_chunk_compression(in_path))
    tally = _Tally(in_path, os.path.getsize(in_path))
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    started = False
    for record in tally.section:
        if not started:
            header = record if isinstance(record, Header) else Header("", "")
            writer.start(profile=header.profile, library=header.library)
            started = True
        _copy_record(writer, record, schema_ids, channel_ids, tally.n)
        tally.add(record)
    if not started:
        writer.start()
    info = tally.info()
    writer.add_metadata(RECOVERY_METADATA, {
        "source": os.path.basename(in_path), "source_bytes": str(info.file_size),
        "bytes_used": str(info.bytes_used), "messages": str(info.message_count),
        "source_damaged": str(info.damaged).lower(),
    })
    writer.finish()
    return info


def _copy_record(writer: Writer, record: Any, schema_ids: dict[int, int], channel_ids: dict[int, int],
                 position: int) -> None:
    """Write one data-section record to ``writer``, mapping schema and channel ids; a message gets
    ``position`` (messages before it) as its sequence."""
    if isinstance(record, Message):
        channel = channel_ids.get(record.channel_id)
        if channel is not None:
            writer.add_message(channel, record.log_time, record.data, record.publish_time,
                               position & 0xFFFFFFFF)
    elif isinstance(record, Schema):
        if record.id not in schema_ids:
            schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
    elif isinstance(record, Channel):
        if record.id not in channel_ids:
            channel_ids[record.id] = writer.register_channel(
                record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0),
                dict(record.metadata))
    elif isinstance(record, Metadata):
        writer.add_metadata(record.name, dict(record.metadata))
    elif isinstance(record, Attachment):
        writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                              record.data)


class TopicCache:
    """Some JSON topics of a log, read in ONE pass (each pass over a log decodes every chunk).

    Offers what the metrics and the report use of :class:`FlightLogReader`: ``path``, ``info``,
    ``metadata()`` and ``json_messages(topic)`` (for the cached topics; a topic the log lacks
    yields nothing, one that was not asked for is a LogReadError).
    """

    def __init__(self, reader: FlightLogReader, topics: Iterable[str]):
        self.path = reader.path
        self.info = reader.info
        self._reader = reader
        self._wanted = set(topics)
        present = sorted(t for t in self._wanted if t in reader.info.topic_types)
        self._data: dict[str, list[tuple[int, Any]]] = {t: [] for t in present}
        if present:
            for message in reader.messages(present):
                self._data[message.topic].append((message.log_time_ns, message.json()))

    def metadata(self) -> list[tuple[str, dict[str, str]]]:
        return self._reader.metadata()

    def json_messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        if topic not in self._wanted:
            raise LogReadError(f"{self.path}: topic {topic} was not read into this cache")
        return iter(self._data.get(topic, []))
