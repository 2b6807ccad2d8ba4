"""shared.recording: round trip, truncated last record, garbage and corrupt files."""

from __future__ import annotations

import os
import warnings

import msgpack
import pytest

from shared.recording import (
    FORMAT,
    VERSION,
    Record,
    RecordingError,
    RecordingTruncatedWarning,
    RecordingWriter,
    open_recording,
    read_recording,
)
from shared.wire import Keys, decode, encode
from shared.wire.vectors import example_messages

KEYS = Keys("cell1")


def _examples() -> list[tuple[str, bytes]]:
    ex = example_messages()
    return [
        (KEYS.body_parts, encode(ex["body_parts"])),
        (KEYS.robot_state, encode(ex["robot_state"])),
        (KEYS.perception_status, encode(ex["perception_status"])),
        (KEYS.body_parts, encode(ex["body_parts_empty"])),
    ]


def _write(path, items, cell="cell1") -> int:
    with RecordingWriter(path, cell, created_ns=123) as rec:
        for i, (key, payload) in enumerate(items):
            rec.write(key, payload, recv_ns=1_000_000_000 + i * 16_666_667)
    return os.path.getsize(path)


def test_round_trip_keeps_keys_times_and_exact_payloads(tmp_path):
    path = tmp_path / "a.hcbfrec"
    items = _examples()
    _write(path, items)
    with open_recording(path) as rec:
        assert rec.header.cell == "cell1"
        assert rec.header.created_ns == 123
        assert rec.header.version == VERSION
        records = list(rec)
    assert records == [
        Record(key, 1_000_000_000 + i * 16_666_667, payload) for i, (key, payload) in enumerate(items)
    ]
    assert decode(records[0].payload, KEYS.message_type_for(records[0].key)) == example_messages()["body_parts"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert list(read_recording(path)) == records


def test_file_is_plain_msgpack(tmp_path):
    path = tmp_path / "a.hcbfrec"
    _write(path, _examples()[:1])
    objs = list(msgpack.Unpacker(open(path, "rb"), raw=False))
    assert objs[0] == {"format": FORMAT, "version": 1, "cell": "cell1", "created_ns": 123}
    assert set(objs[1]) == {"key", "recv_ns", "payload"} and isinstance(objs[1]["payload"], bytes)


def test_writer_defaults_recv_ns_to_now_and_counts(tmp_path):
    import time

    path = tmp_path / "a.hcbfrec"
    before = time.time_ns()
    with RecordingWriter(path, "cell1", fsync_interval_s=0.0) as rec:
        rec.write(KEYS.robot_state, b"x")
        rec.write(KEYS.robot_state, memoryview(b"yz"))
        assert rec.records == 2
    after = time.time_ns()
    records = list(read_recording(path))
    assert [r.payload for r in records] == [b"x", b"yz"]
    assert all(before <= r.recv_ns <= after for r in records)
    assert rec.closed
    rec.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        rec.write(KEYS.robot_state, b"x")


def test_writer_refuses_to_clobber_and_checks_arguments(tmp_path):
    path = tmp_path / "a.hcbfrec"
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
    assert list(read_recording(path)) == []


def test_truncated_last_record_at_every_byte_is_skipped_with_a_warning(tmp_path):
    path = tmp_path / "a.hcbfrec"
    items = _examples()
    full = _write(path, items)
    data = path.read_bytes()
    before_last = _write(tmp_path / "b.hcbfrec", items[:-1])
    assert data[:before_last] == (tmp_path / "b.hcbfrec").read_bytes()
    expected = list(read_recording(tmp_path / "b.hcbfrec"))
    cut = tmp_path / "cut.hcbfrec"
    for size in range(before_last, full):
        cut.write_bytes(data[:size])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = list(read_recording(cut))
        assert got == expected, size
        if size == before_last:
            assert not caught  # ends exactly on a record boundary: nothing lost
        else:
            assert len(caught) == 1 and caught[0].category is RecordingTruncatedWarning, size
            assert f"truncated last record at byte {before_last} skipped" in str(caught[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cut.write_bytes(data)
        assert len(list(read_recording(cut))) == len(items)


def test_truncation_is_also_logged(tmp_path, caplog):
    path = tmp_path / "a.hcbfrec"
    full = _write(path, _examples())
    data = path.read_bytes()
    path.write_bytes(data[: full - 3])
    with pytest.warns(RecordingTruncatedWarning):
        list(read_recording(path))
    assert "truncated last record" in caplog.text


@pytest.mark.parametrize(
    "content, match",
    [
        (b"", "empty"),
        (b"hello, I am not a recording\n" * 10, "not an hcbf recording|unreadable"),
        (bytes(range(256)) * 4, "not an hcbf recording|unreadable"),
        (msgpack.packb({"format": "something-else", "version": 1}), "not an hcbf recording"),
        (msgpack.packb([1, 2, 3]), "not an hcbf recording"),
        (msgpack.packb({"format": FORMAT, "version": 2, "cell": "c", "created_ns": 0}), "version 2"),
        (msgpack.packb({"format": FORMAT, "version": 1, "cell": "", "created_ns": 0}), "cell"),
        (msgpack.packb({"format": FORMAT, "version": 1, "cell": "c", "created_ns": -5}), "created_ns"),
        (msgpack.packb({"format": FORMAT, "version": 1, "cell": "c", "created_ns": 1})[:-2], "no complete header"),
    ],
)
def test_not_a_recording_is_rejected_at_open(tmp_path, content, match):
    path = tmp_path / "garbage.bin"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=match):
        read_recording(path)  # fails before the first next()


def test_corrupt_record_in_the_middle_raises_with_its_offset(tmp_path):
    path = tmp_path / "a.hcbfrec"
    header = msgpack.packb({"format": FORMAT, "version": 1, "cell": "c", "created_ns": 1})
    good = msgpack.packb({"key": "k", "recv_ns": 5, "payload": b"p"}, use_bin_type=True)
    bad = msgpack.packb({"key": "k", "recv_ns": "later", "payload": b"p"}, use_bin_type=True)
    path.write_bytes(header + good + bad + good)
    records = read_recording(path)
    assert next(records) == Record("k", 5, b"p")
    with pytest.raises(RecordingError, match=f"record at byte {len(header) + len(good)}.*recv_ns"):
        next(records)
    path.write_bytes(header + good + msgpack.packb("just a string"))
    with pytest.raises(RecordingError, match="not a map"):
        list(read_recording(path))


def test_extra_fields_are_ignored(tmp_path):
    path = tmp_path / "a.hcbfrec"
    header = msgpack.packb({"format": FORMAT, "version": 1, "cell": "c", "created_ns": 1, "host": "x"})
    rec = msgpack.packb({"key": "k", "recv_ns": 5, "payload": b"p", "note": 1}, use_bin_type=True)
    path.write_bytes(header + rec)
    assert list(read_recording(path)) == [Record("k", 5, b"p")]


def test_large_payload_round_trip_across_read_chunks(tmp_path):
    path = tmp_path / "a.hcbfrec"
    big = os.urandom(900_000)
    with RecordingWriter(path, "c") as rec:
        for i in range(3):
            rec.write("k", big, recv_ns=i)
    assert [r.payload for r in read_recording(path)] == [big] * 3
