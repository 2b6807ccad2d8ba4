"""shared.recording (MCAP): round trip, the MCAP layout as other readers see it, a recording
cut short at every byte and by SIGKILL, garbage and corrupt files, the version-1 converter."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import msgpack
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from shared.recording import (
    MAGIC,
    MESSAGE_ENCODING,
    METADATA_NAME,
    SCHEMA_ENCODING,
    VERSION,
    Record,
    RecordingError,
    RecordingTruncatedWarning,
    RecordingWriter,
    open_recording,
    read_recording,
    source_stamp,
)
from shared.recording_v1 import convert
from shared.wire import SCHEMA_VERSION, Keys, decode, encode, wire_fields
from shared.wire.vectors import example_messages

ROOT = Path(__file__).resolve().parents[2]
KEYS = Keys("cell1")
UNKNOWN_KEY = "hcbf/cell1/newer/thing"  # a key this build does not know


def _examples() -> list[tuple[str, bytes]]:
    ex = example_messages()
    return [
        (KEYS.body_parts, encode(ex["body_parts"])),
        (KEYS.robot_state, encode(ex["robot_state"])),
        (KEYS.perception_status, encode(ex["perception_status"])),
        (KEYS.body_parts, encode(ex["body_parts_empty"])),
        (UNKNOWN_KEY, b"\x93\x01\x02\x03"),
        (KEYS.robot_state, b"not msgpack at all"),  # kept as received, even if nobody can decode it
    ]


def _write(path, items, cell="cell1", **kw) -> int:
    with RecordingWriter(path, cell, created_ns=123, **kw) as rec:
        for i, (key, payload) in enumerate(items):
            rec.write(key, payload, recv_ns=1_000_000_000 + i * 16_666_667)
    return os.path.getsize(path)


def _read_quietly(path) -> list[Record]:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return list(read_recording(path))


def test_round_trip_keeps_keys_order_times_and_exact_payloads(tmp_path):
    path = tmp_path / "a.mcap"
    items = _examples()
    _write(path, items)
    with open_recording(path) as rec:
        assert rec.header.cell == "cell1"
        assert rec.header.created_ns == 123
        assert rec.header.version == VERSION == 2
        assert rec.header.wire_schema == SCHEMA_VERSION
        assert rec.profile == "hcbf" and rec.library.startswith("hcbf/")
        records = list(rec)
    assert records == [Record(key, 1_000_000_000 + i * 16_666_667, payload) for i, (key, payload) in enumerate(items)]
    assert all(type(r.payload) is bytes for r in records)
    assert decode(records[0].payload, KEYS.message_type_for(records[0].key)) == example_messages()["body_parts"]
    assert _read_quietly(path) == records


def test_the_file_is_standard_mcap_with_one_channel_per_key(tmp_path):
    """What the MCAP library (and so Foxglove, the mcap CLI, ROS 2 tools) sees: chunked,
    indexed, CRC-valid; one channel per key with encoding, schema and wire metadata."""
    path = tmp_path / "a.mcap"
    items = _examples()
    _write(path, items)
    data = path.read_bytes()
    assert data[:8] == MAGIC and data[-8:] == MAGIC
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == "hcbf"
        summary = reader.get_summary()
        meta = [m for m in reader.iter_metadata() if m.name == METADATA_NAME]
        messages = list(reader.iter_messages(log_time_order=False))
    assert [m.metadata for m in meta] == [
        {"format": "hcbf-recording", "version": "2", "cell": "cell1", "created_ns": "123",
         "wire_schema": str(SCHEMA_VERSION)}
    ]
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {k for k, _ in items} and len(summary.channels) == 4
    for key, ch in channels.items():
        assert ch.message_encoding == MESSAGE_ENCODING == "msgpack"
        cls = KEYS.message_types.get(key)
        assert ch.metadata == {"message_type": cls.TYPE if cls else "", "wire_schema": str(SCHEMA_VERSION)}
        if cls is None:
            assert ch.schema_id == 0
            continue
        schema = summary.schemas[ch.schema_id]
        assert (schema.name, schema.encoding) == (f"hcbf.{cls.__name__}", SCHEMA_ENCODING)
        doc = json.loads(schema.data)
        assert list(doc["properties"]) == list(wire_fields(cls)) == doc["required"]
        assert doc["properties"]["type"] == {"const": cls.TYPE}
    assert len({c.schema_id for c in summary.channels.values()}) == 4  # one schema per wire type (+ none)
    stats = summary.statistics
    assert stats.message_count == len(items) and stats.chunk_count >= 1 and summary.chunk_indexes
    assert stats.message_start_time == 1_000_000_000
    # messages: same bytes, log_time = receive time, publish_time = the source stamp when there is one
    ex = example_messages()
    got = [(ch.topic, m.data, m.log_time, m.publish_time, m.sequence) for _, ch, m in messages]
    assert [(t, d, lt) for t, d, lt, _, _ in got] == [(k, p, 1_000_000_000 + i * 16_666_667) for i, (k, p) in enumerate(items)]
    assert got[0][3] == ex["body_parts"].header.stamp_ns
    assert got[1][3] == ex["robot_state"].header.stamp_ns
    assert got[4][3] == got[4][2] and got[5][3] == got[5][2]  # no stamp: publish_time = log_time
    assert [s for *_, s in got] == [0, 0, 0, 1, 0, 1]  # per-channel receive counter


def test_source_stamp_reads_only_the_stamp_and_never_raises():
    ex = example_messages()
    assert source_stamp(encode(ex["robot_state"])) == ex["robot_state"].header.stamp_ns
    for junk in (b"", b"\xc1", b"\x81\xa8stamp_ns\xa1x", msgpack.packb([1, 2]), msgpack.packb({"stamp_ns": -1}),
                 msgpack.packb({1: 2}), encode(ex["robot_state"])[:20]):
        assert source_stamp(junk) is None
    # the rest of the payload is not looked at (nor validated)
    assert source_stamp(encode(ex["robot_state"])[:-3]) == ex["robot_state"].header.stamp_ns


def test_writer_defaults_recv_ns_to_now_and_counts(tmp_path):
    path = tmp_path / "a.mcap"
    before = time.time_ns()
    with RecordingWriter(path, "cell1", fsync_interval_s=0.0) as rec:
        rec.write(KEYS.robot_state, b"x")
        rec.write(KEYS.robot_state, memoryview(b"yz"))
        assert rec.records == 2
        assert rec.bytes_written > 0
    after = time.time_ns()
    records = list(read_recording(path))
    assert [r.payload for r in records] == [b"x", b"yz"]
    assert all(before <= r.recv_ns <= after for r in records)
    assert rec.closed and rec.bytes_written == os.path.getsize(path)
    rec.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        rec.write(KEYS.robot_state, b"x")


def test_writer_refuses_to_clobber_and_checks_arguments(tmp_path):
    path = tmp_path / "a.mcap"
    _write(path, [])
    with pytest.raises(FileExistsError):
        RecordingWriter(path, "cell1")
    with RecordingWriter(path, "cell1", overwrite=True) as rec:
        with pytest.raises(ValueError, match="recv_ns"):
            rec.write(KEYS.robot_state, b"x", recv_ns=-1)
        with pytest.raises(ValueError, match="key"):
            rec.write("", b"x")
    with pytest.raises(ValueError, match="cell"):
        RecordingWriter(tmp_path / "b", "bad/cell")
    with pytest.raises(ValueError, match="fsync_interval_s"):
        RecordingWriter(tmp_path / "c", "cell1", fsync_interval_s=-1)
    assert _read_quietly(path) == []


def test_cut_at_every_byte_reads_every_complete_chunk(tmp_path):
    """A recording cut anywhere (writer killed) reads back exactly the messages of the chunks
    that are whole, in order, with one warning; cut after the data section: all, no warning."""
    path = tmp_path / "a.mcap"
    items = _examples()
    full = _write(path, items, fsync_interval_s=0.0)  # every message closes its chunk
    data = path.read_bytes()
    expected = _read_quietly(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunk_ends = sorted(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    assert len(chunk_ends) == len(items)
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")
    meta_end = header_end + 9 + int.from_bytes(data[header_end + 1:header_end + 9], "little")
    data_end = summary.chunk_indexes[-1].chunk_start_offset  # the data section ends after the last chunk's indexes
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data)
    # every byte of the data section; the summary after it (indexes only) at a stride;
    # longest first, so each cut is one truncate of the same file
    for size in sorted([*range(data_end + 64), *range(data_end + 64, full, 61)], reverse=True):
        os.truncate(cut, size)
        if size < meta_end:
            with pytest.raises(RecordingError, match="empty|no complete"):
                read_recording(cut)
            continue
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = list(read_recording(cut))
        whole = sum(end <= size for end in chunk_ends)
        if size > data_end and data[size - 1:size] and not caught:
            assert got == expected, size  # data section complete: only the summary is missing
            continue
        assert got == expected[:whole], size
        assert len(caught) == 1 and caught[0].category is RecordingTruncatedWarning, size
        assert "incomplete recording" in str(caught[0].message) and f"read {whole} messages" in str(caught[0].message)
    assert _read_quietly(path) == expected


def test_truncation_is_also_logged(tmp_path, caplog):
    path = tmp_path / "a.mcap"
    _write(path, _examples(), fsync_interval_s=0.0)
    with open(path, "rb") as f:
        third = make_reader(f).get_summary().chunk_indexes[2]
    path.write_bytes(path.read_bytes()[: third.chunk_start_offset + 10])
    with pytest.warns(RecordingTruncatedWarning, match=r"up to byte \d+, the \d+ bytes after it"):
        list(read_recording(path))
    assert "incomplete recording" in caplog.text


def test_an_open_writer_has_its_flushed_chunks_on_disk(tmp_path):
    """What a crash leaves: everything up to the last flush interval reads back."""
    path = tmp_path / "a.mcap"
    with RecordingWriter(path, "cell1", fsync_interval_s=0.01) as rec:
        for key, payload in _examples()[:3]:
            rec.write(key, payload)
        time.sleep(0.02)
        rec.maybe_flush()  # what `hcbf record` calls while no sample arrives
        snapshot = tmp_path / "snapshot.mcap"
        snapshot.write_bytes(path.read_bytes())
    with pytest.warns(RecordingTruncatedWarning):
        got = list(read_recording(snapshot))
    assert [r.payload for r in got] == [p for _, p in _examples()[:3]]


_KILLED_WRITER = """
import sys, time
from shared.recording import RecordingWriter
with RecordingWriter(sys.argv[1], "cell1", fsync_interval_s=0.02) as rec:
    i = 0
    while True:
        rec.write("hcbf/cell1/robot/state", b"%08d" % i + bytes(300))
        i += 1
        if i == 200:
            print("ready", flush=True)
        time.sleep(0.0005)
"""


def test_a_recorder_killed_with_sigkill_leaves_a_readable_prefix(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    with pytest.warns(RecordingTruncatedWarning):
        got = list(read_recording(path))
    assert len(got) >= 200
    assert [int(r.payload[:8]) for r in got] == list(range(len(got)))  # a prefix, in order, nothing garbled


@pytest.mark.parametrize(
    "content, match",
    [
        (b"", "empty"),
        (b"hello, I am not a recording\n" * 10, "not an hcbf recording"),
        (bytes(range(256)) * 4, "not an hcbf recording"),
        (MAGIC[:5], "no complete MCAP header"),
        (MAGIC, "no complete header"),
        (msgpack.packb({"format": "something-else", "version": 1}), "not an hcbf recording"),
        (msgpack.packb({"format": "hcbf-recording", "version": 1, "cell": "c", "created_ns": 1}),
         "version-1 hcbf recording.*hcbf record convert"),
    ],
)
def test_not_a_recording_is_rejected_at_open(tmp_path, content, match):
    path = tmp_path / "garbage.bin"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=match):
        read_recording(path)  # fails before the first next()


def _foreign_mcap(path, metadata: dict[str, str] | None) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        if metadata is not None:
            w.add_metadata(METADATA_NAME, metadata)
        cid = w.register_channel("/chatter", "json", 0)
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()


@pytest.mark.parametrize(
    "metadata, match",
    [
        (None, "MCAP file but not an hcbf recording"),
        ({"format": "other"}, "format must be"),
        ({"format": "hcbf-recording", "version": "3", "cell": "c", "created_ns": "1"}, "version '3'"),
        ({"format": "hcbf-recording", "version": "2", "cell": "", "created_ns": "1"}, "cell"),
        ({"format": "hcbf-recording", "version": "2", "cell": "c", "created_ns": "-5"}, "created_ns"),
    ],
)
def test_other_mcap_files_are_rejected_at_open(tmp_path, metadata, match):
    path = tmp_path / "other.mcap"
    _foreign_mcap(path, metadata)
    with pytest.raises(RecordingError, match=match):
        read_recording(path)


def test_corruption_in_a_complete_file_raises_with_its_offset(tmp_path):
    path = tmp_path / "a.mcap"
    big = os.urandom(20_000)  # incompressible: the chunk's bytes are the payload's
    _write(path, [(KEYS.robot_state, big)])
    data = bytearray(path.read_bytes())
    at = data.index(big[:32])
    with open(path, "rb") as f:
        chunk_at = make_reader(f).get_summary().chunk_indexes[0].chunk_start_offset
    data[at + 1000] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=f"chunk .*at byte {chunk_at}: corrupt recording"):
        list(read_recording(path))


def test_large_payloads_across_chunks(tmp_path):
    path = tmp_path / "a.mcap"
    big = os.urandom(900_000)
    with RecordingWriter(path, "c") as rec:
        for i in range(3):
            rec.write("k", big, recv_ns=i)
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.chunk_count >= 2
    assert [r.payload for r in _read_quietly(path)] == [big] * 3


# ----------------------------------------------------------------- version 1 -> MCAP


def _v1_file(path, records, cell="cell1", cut=0) -> None:
    data = msgpack.packb({"format": "hcbf-recording", "version": 1, "cell": cell, "created_ns": 77})
    for key, recv, payload in records:
        data += msgpack.packb({"key": key, "recv_ns": recv, "payload": payload}, use_bin_type=True)
    path.write_bytes(data[: len(data) - cut])


def test_convert_keeps_every_record(tmp_path):
    old, new = tmp_path / "old.hcbfrec", tmp_path / "new.mcap"
    records = [Record(k, 5 + i, p) for i, (k, p) in enumerate(_examples())]
    _v1_file(old, records)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert convert(old, new) == (len(records), False)
    with open_recording(new) as rec:
        assert (rec.header.cell, rec.header.created_ns) == ("cell1", 77)
        assert list(rec) == records
    with pytest.raises(FileExistsError):
        convert(old, new)


def test_convert_a_truncated_old_file_keeps_the_whole_records_and_says_so(tmp_path):
    old, new = tmp_path / "old.hcbfrec", tmp_path / "new.mcap"
    records = [Record(k, 5 + i, p) for i, (k, p) in enumerate(_examples())]
    _v1_file(old, records, cut=3)
    with pytest.warns(RecordingTruncatedWarning, match="truncated last record"):
        assert convert(old, new) == (len(records) - 1, True)
    assert _read_quietly(new) == records[:-1]


def test_convert_refuses_what_is_not_an_old_recording_and_leaves_nothing(tmp_path):
    new = tmp_path / "new.mcap"
    _write(tmp_path / "already.mcap", _examples())
    with pytest.raises(RecordingError, match="already an MCAP recording"):
        convert(tmp_path / "already.mcap", new)
    (tmp_path / "junk").write_bytes(b"junk" * 10)
    with pytest.raises(RecordingError, match="not an hcbf recording"):
        convert(tmp_path / "junk", new)
    assert not new.exists()


def test_the_bridge_fixture_was_converted_record_for_record():
    """tests/fixtures/bridge/stack_qdot_safe.mcap: the recorded stack run, converted from its
    version-1 original (612 qdot_safe records, 4 s): same count and span as before."""
    from hcbf.bench.recorded import FIXTURE

    records = _read_quietly(FIXTURE)
    assert len(records) == 612 and {r.key for r in records} == {"hcbf/rec/safety/qdot_safe"}
    assert 3.9 <= (records[-1].recv_ns - records[0].recv_ns) / 1e9 <= 4.1


def test_record_convert_command_and_the_error_that_points_to_it(tmp_path, capsys):
    from hcbf import cli

    old, new = tmp_path / "old.hcbfrec", tmp_path / "new.mcap"
    _v1_file(old, [Record(KEYS.robot_state, 5, encode(example_messages()["robot_state"]))])
    assert cli.main(["report", str(old)]) == 2
    assert f"hcbf record convert {old}" in capsys.readouterr().err
    assert cli.main(["record", "convert", str(old), str(new)]) == 0
    assert "1 messages" in capsys.readouterr().out
    assert cli.main(["record", "convert", str(old), str(new)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert cli.main(["record", "convert", str(old), str(new), "--overwrite"]) == 0
    assert cli.main(["report", str(new)]) == 0
    assert cli.main(["record"]) == 2  # no --out, no action
    assert "--out FILE is required" in capsys.readouterr().err
