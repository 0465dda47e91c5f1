"""Reading complete and damaged flight logs, recovery, and ``mpflight log`` on real files."""
from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from companion.logger import FlightLog
from companion.logread import MCAP_MAGIC, LogReadError, open_log, recover
from tests import log_writer_process
from tests.log_traffic import frames

ROOT = Path(__file__).resolve().parents[1]
N_FRAMES = 1500
MISSION = b"QGC WPL 110\n"


@pytest.fixture(scope="module")
def complete_log(tmp_path_factory):
    """A complete log of 6 s of traffic, in small chunks so that a cut falls between many."""
    path = tmp_path_factory.mktemp("logs") / "complete.mcap"
    logged = list(frames(N_FRAMES, seed=5))
    with FlightLog(str(path), metadata={"seed": 5}, chunk_size=32 * 1024) as log:
        log.attach("mission.waypoints", MISSION, "text/plain")
        for f in logged:
            log.mavlink(f.direction, f.raw, f.msg, f.time_ns, f.peer)
            if f.msg.msgname == "HIL_ACTUATOR_CONTROLS":
                log.topic("/mpc/output", "mpflight.MpcOutput",
                          {"u": f.msg.controls[:4], "region": 3, "fallback": False}, f.time_ns)
    return path, logged


@pytest.fixture(scope="module")
def cut_log(complete_log, tmp_path_factory):
    """The complete log cut at 60 % of its bytes, and the count of messages in the chunks that
    end before the cut, computed from the complete file's chunk index."""
    path, _ = complete_log
    data = path.read_bytes()
    cut = int(0.6 * len(data))
    cut_path = tmp_path_factory.mktemp("cut") / "cut.mcap"
    cut_path.write_bytes(data[:cut])
    chunks = _chunk_message_counts(path)
    assert len(chunks) > 10
    expected = sum(n for start, length, n in chunks if start + length <= cut)
    return cut_path, expected


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    return [(m.topic, m.log_time_ns, m.sequence, m.data) for m in open_log(path).messages()]


def test_complete_log_is_read_through_its_index(complete_log):
    path, logged = complete_log
    reader = open_log(path)
    info = reader.info
    assert info.indexed and not info.damaged and info.bytes_used == info.file_size
    n_controls = sum(f.msg.msgname == "HIL_ACTUATOR_CONTROLS" for f in logged)
    assert info.message_count == 2 * len(logged) + n_controls
    assert info.topic_counts["/mpc/output"] == n_controls
    assert info.topic_counts["/mavlink/in/raw"] == sum(f.direction == "in" for f in logged)
    assert info.end_time_ns == logged[-1].time_ns and info.start_time_ns == 0
    messages = list(reader.messages())
    assert [m.sequence for m in messages] == list(range(info.message_count))
    assert list(reader.mavlink_frames("in")) == [(f.time_ns, "bridge", f.raw) for f in logged
                                                 if f.direction == "in"]
    first_sent = next(f.msg for f in logged if f.msg.msgname == "HIL_ACTUATOR_CONTROLS")
    first = next(reader.json_messages("/mpc/output"))[1]
    assert first == {"u": first_sent.controls[:4], "region": 3, "fallback": False}
    assert ("run", {"seed": "5"}) in reader.metadata()
    assert [(a.name, a.data) for a in reader.attachments()] == [("mission.waypoints", MISSION)]


def test_sequence_is_the_file_position_also_when_chunks_are_skipped(complete_log, cut_log):
    """Reading a few topics skips the chunks without them (counted from their message indexes):
    the positions are those of the full read, through the index and by streaming; the MCAP
    sequence field (foxglove-sdk's per-channel counter) is not what is reported."""
    path, _ = complete_log
    rare = ["/mavlink/in/HEARTBEAT", "/mavlink/out/SYS_STATUS"]
    for log in (path, cut_log[0]):
        reader = open_log(log)
        everything = {m.sequence: (m.topic, m.log_time_ns, m.data) for m in reader.messages()}
        picked = list(reader.messages(rare))
        assert 5 <= len(picked) and {m.topic for m in picked} == set(rare)
        assert all(everything[m.sequence] == (m.topic, m.log_time_ns, m.data) for m in picked)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    with_rare = [c for c in summary.chunk_indexes
                 if {summary.channels[i].topic for i in c.message_index_offsets} & set(rare)]
    assert 0 < len(with_rare) < len(summary.chunk_indexes) / 2   # most chunks were skipped


def test_some_topics_are_read_at_their_indexed_offsets_as_the_full_read_gives_them(complete_log,
                                                                                   tmp_path):
    """A read of some topics parses only their messages, at the offsets of the chunks' message
    indexes (``FlightLogReader._chunk_by_index``): the same messages, times, positions and
    bytes as the full read; a message index that points elsewhere falls back to parsing the
    chunk (same answer), and a corrupt chunk is still an error naming it."""
    path, _ = complete_log
    topics = ["/mpc/output", "/mavlink/out/HIL_ACTUATOR_CONTROLS", "/mavlink/in/HIL_SENSOR"]

    def picked(log):
        return [(m.sequence, m.topic, m.log_time_ns, m.publish_time_ns, m.data)
                for m in open_log(log).messages(topics)]
    everything = {m.sequence: (m.sequence, m.topic, m.log_time_ns, m.publish_time_ns, m.data)
                  for m in open_log(path).messages()}
    fast = picked(path)
    assert len(fast) > 1000 and {t for _, t, *_ in fast} == set(topics)
    assert fast == [everything[seq] for seq, *_ in fast]
    assert [seq for seq, *_ in fast] == sorted(everything[seq][0] for seq, *_ in fast
                                              if everything[seq][1] in topics)
    assert len(fast) == sum(v[1] in topics for v in everything.values())

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    index = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[3]
    cid = next(c for c, ch in summary.channels.items() if ch.topic == "/mpc/output")
    data = bytearray(path.read_bytes())
    first_entry = index.message_index_offsets[cid] + 1 + 8 + 2 + 4   # its first (time, offset)
    data[first_entry + 8:first_entry + 16] = (1).to_bytes(8, "little")   # offset 1: no message
    moved = tmp_path / "moved_index.mcap"
    moved.write_bytes(bytes(data))
    assert picked(moved) == fast

    data = bytearray(path.read_bytes())
    middle = index.chunk_start_offset + index.chunk_length // 2
    data[middle:middle + 64] = bytes(64)
    corrupt = tmp_path / "corrupt_chunk.mcap"
    corrupt.write_bytes(bytes(data))
    with pytest.raises(LogReadError, match=f"the chunk at byte {index.chunk_start_offset} is corrupt"):
        picked(corrupt)


def test_log_cut_at_60_percent_recovers_every_complete_chunk(complete_log, cut_log, tmp_path):
    path, _ = complete_log
    cut_path, expected = cut_log
    reader = open_log(cut_path)
    info = reader.info
    assert info.damaged and not info.indexed
    assert info.message_count == expected
    assert info.bytes_used <= info.file_size < path.stat().st_size
    recovered = _messages(cut_path)
    assert recovered == _messages(path)[:expected]   # exactly the first messages, bytes and order
    assert ("run", {"seed": "5"}) in reader.metadata()
    assert [(a.name, a.data) for a in reader.attachments()] == [("mission.waypoints", MISSION)]

    out = tmp_path / "recovered.mcap"
    assert recover(cut_path, out).message_count == expected
    with open(out, "rb") as f:
        mcap = make_reader(f)
        summary = mcap.get_summary()
        assert summary is not None and summary.statistics.message_count == expected
        metadata = {m.name: m.metadata for m in mcap.iter_metadata()}
    with open(path, "rb") as f:
        original = make_reader(f).get_summary()
    assert {(s.name, s.encoding, s.data) for s in summary.schemas.values()} == {
        (s.name, s.encoding, s.data) for s in original.schemas.values()}
    assert sorted((c.topic, c.message_encoding, tuple(c.metadata.items())) for c in summary.channels.values()) \
        == sorted((c.topic, c.message_encoding, tuple(c.metadata.items())) for c in original.channels.values())
    assert metadata["run"] == {"seed": "5"}
    assert metadata["recovery"]["messages"] == str(expected)
    assert _messages(out) == recovered
    assert open_log(out).info.indexed
    with open(out, "rb") as f:   # every chunk's CRC checks out through the mcap reader
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == expected


def test_sigkilled_writer_keeps_every_message_up_to_its_last_flush(tmp_path):
    path, side = tmp_path / "killed.mcap", tmp_path / "flushed.txt"
    proc = subprocess.Popen([sys.executable, "-m", "tests.log_writer_process", str(path), str(side)],
                            cwd=ROOT)
    try:
        deadline = time.monotonic() + 60
        while not (side.exists() and len(side.read_text().split()) >= 2):
            assert proc.poll() is None, "the writer process ended early"
            assert time.monotonic() < deadline, "the writer did not flush twice within 60 s"
            time.sleep(0.05)
        time.sleep(0.4)   # into the next second: some messages are in the open chunk only
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    counts = [int(n) for n in side.read_text().split()]
    reported = counts[-1]
    assert reported > 100 and counts == sorted(counts)

    reader = open_log(path)
    info = reader.info
    print(f"writer reported {reported} messages flushed; {info.message_count} recovered, "
          f"{info.bytes_used} of {info.file_size} bytes used")
    assert info.damaged and not info.indexed
    assert info.message_count >= reported
    # what was recovered is exactly the writer's first messages: regenerate its frames
    n_frames_in = info.topic_counts["/mavlink/in/raw"]
    expected_in = [(f.time_ns, f.peer, f.raw) for f in frames(N_FRAMES * 20, seed=log_writer_process.SEED)
                   if f.direction == "in"][:n_frames_in]
    assert list(reader.mavlink_frames("in")) == expected_in
    assert [m.sequence for m in reader.messages()] == list(range(info.message_count))
    assert ("run", {"seed": str(log_writer_process.SEED)}) in reader.metadata()

    out = tmp_path / "recovered.mcap"
    recover(path, out)
    with open(out, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == info.message_count


def _chunk_message_counts(path: Path) -> list[tuple[int, int, int]]:
    """(start offset, length, messages) of every chunk, from the file's own chunk index."""
    out = []
    with open(path, "rb") as f:
        for index in make_reader(f).get_summary().chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)))
            out.append((index.chunk_start_offset, index.chunk_length,
                        sum(isinstance(r, Message) for r in records)))
    return out


@settings(max_examples=20, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(min_value=0.0, max_value=1.0))
def test_any_cut_recovers_exactly_the_chunks_before_it(complete_log, tmp_path, fraction):
    path, _ = complete_log
    data = path.read_bytes()
    cut = max(len(MCAP_MAGIC), int(fraction * len(data)))
    cut_path = tmp_path / "any_cut.mcap"
    cut_path.write_bytes(data[:cut])
    chunks = _chunk_message_counts(path)
    expected = sum(n for start, length, n in chunks if start + length <= cut)
    reader = open_log(cut_path)
    assert reader.info.message_count == expected
    assert reader.info.indexed == (cut == len(data))
    if expected < sum(n for _, _, n in chunks):
        assert reader.info.damaged
    assert [m.sequence for m in reader.messages()] == list(range(expected))


def test_corrupt_chunk_in_an_indexed_log_is_an_error_and_recover_keeps_what_precedes(complete_log, tmp_path):
    path, _ = complete_log
    chunks = _chunk_message_counts(path)
    bad = len(chunks) // 2
    offset, length, _ = chunks[bad]
    data = bytearray(path.read_bytes())
    middle = offset + length // 2
    data[middle:middle + 64] = bytes(64)   # zero 64 bytes inside the compressed chunk
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(bytes(data))
    reader = open_log(corrupt)
    assert reader.info.indexed   # the summary is intact
    with pytest.raises(LogReadError, match=f"corrupt.mcap: the chunk at byte {offset} is corrupt"):
        for _ in reader.messages():
            pass
    info = recover(corrupt, tmp_path / "fixed.mcap")
    assert info.damaged and info.message_count == sum(n for _, _, n in chunks[:bad])
    assert open_log(tmp_path / "fixed.mcap").info.message_count == info.message_count


def test_log_killed_before_its_first_chunk_keeps_its_metadata(tmp_path):
    path = tmp_path / "early.mcap"
    log = FlightLog(str(path), metadata={"seed": 9}, flush_interval_s=None)
    f = next(frames(1))
    log.mavlink(f.direction, f.raw, f.msg, f.time_ns, f.peer)
    snapshot = tmp_path / "snapshot.mcap"
    snapshot.write_bytes(path.read_bytes())   # what a SIGKILL now would leave
    log.close()
    info = open_log(snapshot).info
    assert info.damaged and info.message_count == 0 and ("run", {"seed": "9"}) in info.metadata
    recover(snapshot, tmp_path / "out.mcap")
    assert open_log(tmp_path / "out.mcap").info.indexed


def test_unreadable_inputs_are_errors_naming_the_file(tmp_path, complete_log):
    not_mcap = tmp_path / "notes.txt"
    not_mcap.write_text("hello")
    with pytest.raises(LogReadError, match="notes.txt: not an MCAP file"):
        open_log(not_mcap)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogReadError, match="empty.mcap: empty file"):
        open_log(empty)
    with pytest.raises(LogReadError, match="missing.mcap: cannot read"):
        open_log(tmp_path / "missing.mcap")
    with pytest.raises(LogReadError, match=r"unknown topic /nope; the log has: .*/mpc/output"):
        open_log(complete_log[0]).messages("/nope")
    with pytest.raises(LogReadError, match="other than its input"):
        recover(complete_log[0], complete_log[0])


# --------------------------------------------------------------------------------- the CLI
def _mpflight(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mpflight", "log", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_cli_info_on_complete_and_damaged_logs(complete_log, cut_log):
    path, logged = complete_log
    done = _mpflight("info", str(path))
    assert done.returncode == 0, done.stderr
    n_in = sum(f.direction == "in" for f in logged)
    assert "complete, indexed" in done.stdout
    assert any(line.split()[:2] == ["/mavlink/in/raw", str(n_in)] for line in done.stdout.splitlines())
    assert "seed = 5" in done.stdout and "mission.waypoints (text/plain" in done.stdout
    assert f"duration: {logged[-1].time_ns * 1e-9:.3f} s" in done.stdout

    cut_path, expected = cut_log
    damaged = _mpflight("info", str(cut_path))
    assert damaged.returncode == 0, damaged.stderr
    assert f"recovered {expected} messages from a damaged log" in damaged.stdout


def test_cli_export_flattens_arrays_into_columns(complete_log, tmp_path):
    path, logged = complete_log
    out = tmp_path / "controls.csv"
    done = _mpflight("export", str(path), "--topic", "/mavlink/out/HIL_ACTUATOR_CONTROLS", "--csv", str(out))
    assert done.returncode == 0, done.stderr
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    sent = [f for f in logged if f.msg.msgname == "HIL_ACTUATOR_CONTROLS"]
    assert len(rows) == len(sent)
    assert [f"controls[{i}]" for i in range(16)] == [c for c in rows[0] if c.startswith("controls")]
    for row, frame in zip(rows, sent):
        assert int(row["log_time_ns"]) == frame.time_ns and row["peer"] == "bridge"
        assert [float(row[f"controls[{i}]"]) for i in range(16)] == frame.msg.controls


def test_cli_errors_name_the_file_and_the_topics(complete_log, tmp_path):
    path, _ = complete_log
    unknown = _mpflight("export", str(path), "--topic", "/nope", "--csv", str(tmp_path / "x.csv"))
    assert unknown.returncode == 2
    assert str(path) in unknown.stderr and "/mpc/output" in unknown.stderr
    assert not (tmp_path / "x.csv").exists()
    not_mcap = tmp_path / "plan.txt"
    not_mcap.write_text("QGC WPL 110\n")
    bad = _mpflight("info", str(not_mcap))
    assert bad.returncode == 2 and f"{not_mcap}: not an MCAP file" in bad.stderr


def test_cli_recover_writes_an_indexed_log(cut_log, tmp_path):
    cut_path, expected = cut_log
    out = tmp_path / "fixed.mcap"
    done = _mpflight("recover", str(cut_path), str(out))
    assert done.returncode == 0, done.stderr
    assert f"recovered {expected} messages from a damaged log" in done.stdout
    with open(out, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == expected
