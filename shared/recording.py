"""Bus recordings: every sample of a cell with its receive time, in MCAP.

Used by ``hcbf record`` / ``replay`` / ``report``, the perception ``replay`` source and the
bridge bench's recorded case. The file is a standard MCAP file (https://mcap.dev, written with
the ``mcap`` package's defaults: zstd-compressed chunks of at most 1 MiB, message and chunk
indexes, statistics, summary, CRC of every chunk and of the summary), so the MCAP CLI,
Foxglove and the ROS 2 tools can open it; its layout (version 2 of the recording format;
version 1 was a concatenated-msgpack stream, :mod:`shared.recording_v1`)::

    profile "hcbf", library "hcbf/<version> mcap-python/<version>"
    metadata "hcbf.recording": {"format": "hcbf-recording", "version": "2", "cell": "cell1",
                                "created_ns": "1712...", "wire_schema": "2"}
    schema   "hcbf.BodyParts" (encoding "jsonschema"): the wire map of that message type
    channel  topic "hcbf/cell1/perception/body_parts", message encoding "msgpack",
             metadata {"message_type": "body_parts", "wire_schema": "2"}
    message  log_time = receive time, publish_time = the message's header.stamp_ns,
             sequence = per-channel receive counter, data = the exact wire payload
    ...

* One channel per Zenoh key, created when the key's first sample arrives. A key of the cell
  that this code does not know (e.g. from a newer build) gets a channel without a schema and
  ``message_type`` ``""``.
* ``log_time`` is ``time.time_ns()`` when the recorder received the sample; ``publish_time``
  is the source stamp (``stamp_ns``) read from the payload without validating it, or the
  receive time when the payload has none (the MCAP rule for "not available").
* ``data`` is the exact bytes that travelled on the bus, never re-encoded: a recording can
  hold messages that the current code would reject, and a replay decodes (and validates) them
  like any subscriber would. ``wire_schema`` says which wire schema the *recorder* spoke; each
  payload carries its own ``schema`` field.
* The schema record is a JSON Schema of the msgpack map (field names, order, JSON types; the
  units and ranges are in docs/wire.md). MCAP's registry pairs ``jsonschema`` with JSON
  messages; here it only documents the map, the data stays msgpack.

Reading (:func:`open_recording`): the records come in file order, which is receive order (a
wall-clock step backwards never reorders them). The reader walks the file from the start and
needs neither the summary nor the index, so a recording cut short (writer killed, disk full,
power lost) is read up to its last complete chunk: the unfinished rest is skipped with a
:class:`RecordingTruncatedWarning` (also logged) naming the byte offset. In a complete file
(MCAP footer present) any unreadable record or chunk CRC mismatch raises
:class:`RecordingError` with its byte offset. A version-1 file is refused with an error that
names the converter (``hcbf record convert OLD NEW``).

Writing and durability (:class:`RecordingWriter`): samples are buffered in the chunk in
progress; every ``fsync_interval_s`` (default 1 s) that chunk is closed, written and
``fsync``-ed (checked on each write and by :meth:`~RecordingWriter.maybe_flush`, which
``hcbf record`` calls while idle), and a chunk is also closed when it reaches 1 MiB. So a
recorder killed at any moment loses at most the last ``fsync_interval_s`` of samples, and
what is on disk reads back. :meth:`~RecordingWriter.close` writes the summary and index.

Example::

    with RecordingWriter("run1.mcap", cell="cell1") as rec:
        rec.write(keys.body_parts, payload)            # recv_ns = time.time_ns()
    for r in read_recording("run1.mcap"):
        msg = decode(r.payload, keys.message_type_for(r.key))
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import os
import struct
import threading
import time
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import msgpack
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import LIBRARY_IDENTIFIER, Writer

from shared.wire import MAX_PAYLOAD_BYTES, SCHEMA_VERSION, Keys
from shared.wire import Message as WireMessage
from shared.wire import wire_fields

__all__ = [
    "FORMAT",
    "MESSAGE_ENCODING",
    "METADATA_NAME",
    "PROFILE",
    "SCHEMA_ENCODING",
    "VERSION",
    "Record",
    "Recording",
    "RecordingError",
    "RecordingHeader",
    "RecordingTruncatedWarning",
    "RecordingWriter",
    "channel_metadata",
    "open_recording",
    "read_recording",
    "source_stamp",
    "wire_json_schema",
]

log = logging.getLogger(__name__)

FORMAT = "hcbf-recording"
#: Version of the recording layout (1: the msgpack stream of shared.recording_v1; 2: MCAP).
VERSION = 2
PROFILE = "hcbf"
METADATA_NAME = "hcbf.recording"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_RECORD = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
#: Largest top-level record the reader loads: a chunk is <= 1 MiB plus one message (<= 1 MiB
#: payload); anything far bigger is corruption, not data.
_MAX_RECORD = 64 * 1024 * 1024


class RecordingError(ValueError):
    """The file is not a (readable) hcbf recording; the message says where and why."""


class RecordingTruncatedWarning(UserWarning):
    """The recording ends without its MCAP footer (writer killed): read to the last whole chunk."""


class Record(NamedTuple):
    """One recorded sample."""

    key: str
    #: ``time.time_ns()`` when the recorder received the sample (MCAP ``log_time``).
    recv_ns: int
    #: The exact wire payload.
    payload: bytes


@dataclass(frozen=True)
class RecordingHeader:
    """The ``hcbf.recording`` metadata record of a recording."""

    cell: str
    created_ns: int
    version: int = VERSION
    format: str = FORMAT
    #: Wire schema version of the code that recorded (each payload carries its own).
    wire_schema: int = SCHEMA_VERSION

    def to_map(self) -> dict[str, str]:
        return {
            "format": self.format,
            "version": str(self.version),
            "cell": self.cell,
            "created_ns": str(self.created_ns),
            "wire_schema": str(self.wire_schema),
        }


# ------------------------------------------------------------------------- wire -> MCAP


def source_stamp(payload: bytes) -> int | None:
    """``stamp_ns`` of a wire payload (top-level map entry), without validating the rest."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        return None
    try:
        u = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=len(payload) + 1)
        u.feed(payload)
        for _ in range(u.read_map_header()):
            if u.unpack() == "stamp_ns":
                v = u.unpack()
                return v if type(v) is int and 0 <= v < 1 << 64 else None
            u.skip()
    except Exception:  # noqa: BLE001 - any malformed payload just has no stamp
        return None
    return None


_JSON_TYPES: dict[str, dict[str, Any]] = {
    "str": {"type": "string"},
    "int": {"type": "integer"},
    "float": {"type": "number"},
    "bool": {"type": "boolean"},
    "np.ndarray": {"type": "array", "$comment": "float64 (or int64) values; a matrix is an array of rows"},
    "list[str]": {"type": "array", "items": {"type": "string"}},
}


def _json_type(annotation: Any) -> dict[str, Any]:
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    if text in _JSON_TYPES:
        return dict(_JSON_TYPES[text])
    if text.startswith("dict[int"):
        return {"type": "object", "$comment": "msgpack map with integer keys"}
    if text.startswith("dict["):
        return {"type": "object"}
    return {}


def wire_json_schema(cls: type[WireMessage]) -> dict[str, Any]:
    """A JSON Schema of the msgpack map of ``cls`` (the schema record of its channels)."""
    body = {f.name: _json_type(f.type) for f in dataclasses.fields(cls) if f.name != "header"}  # type: ignore[arg-type]
    head: dict[str, dict[str, Any]] = {
        "type": {"const": cls.TYPE},
        "schema": {"const": SCHEMA_VERSION},
        "stamp_ns": {"type": "integer", "minimum": 0},
        "seq": {"type": "integer", "minimum": 0},
        "frame": {"type": "string"},
    }
    fields = wire_fields(cls)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": cls.__name__,
        "description": f"hcbf wire message {cls.TYPE!r}, schema version {SCHEMA_VERSION}: one msgpack map "
        f"(message encoding {MESSAGE_ENCODING!r}) with these keys in this order; units and ranges in docs/wire.md",
        "type": "object",
        "properties": {name: head.get(name, body.get(name, {})) for name in fields},
        "required": list(fields),
        "additionalProperties": False,
    }


def channel_metadata(cls: type[WireMessage] | None) -> dict[str, str]:
    """Metadata of the channel of a key carrying ``cls`` (None: a key this code does not know)."""
    return {"message_type": cls.TYPE if cls is not None else "", "wire_schema": str(SCHEMA_VERSION)}


def _library() -> str:
    try:
        from importlib.metadata import version

        hcbf = version("hcbf")
    except Exception:  # noqa: BLE001 - not installed (source tree)
        hcbf = "0"
    return f"hcbf/{hcbf} {LIBRARY_IDENTIFIER}"


# ---------------------------------------------------------------------------------- writing


class RecordingWriter:
    """Append samples to a new MCAP recording; a context manager, safe to share between threads.

    ``RecordingWriter(path, cell)`` creates ``path`` (``FileExistsError`` if it exists, unless
    ``overwrite=True``: a recording is never clobbered by accident) and writes the MCAP header
    and the ``hcbf.recording`` metadata. See the module docstring for the durability guarantees.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        cell: str,
        *,
        overwrite: bool = False,
        fsync_interval_s: float | None = 1.0,
        created_ns: int | None = None,
    ) -> None:
        keys = Keys(cell)  # ValueError for a cell that is not one key-expression chunk
        if fsync_interval_s is not None and not fsync_interval_s >= 0:
            raise ValueError(f"fsync_interval_s must be >= 0 or None, got {fsync_interval_s!r}")
        self.path = Path(path)
        self.header = RecordingHeader(cell=cell, created_ns=time.time_ns() if created_ns is None else int(created_ns))
        self.fsync_interval_s = fsync_interval_s
        self.records = 0
        self._types = keys.message_types
        self._channels: dict[str, int] = {}
        self._counts: dict[int, int] = {}
        self._schemas: dict[type, int] = {}
        self._closed_size = 0
        self._pending = 0  # messages not yet handed to the OS (in the chunk in progress)
        self._lock = threading.Lock()
        self._file = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115
        self._last_sync = time.monotonic()
        try:
            self._mcap = Writer(self._file)  # the library's defaults: chunked, zstd, indexed, CRCs
            self._mcap.start(profile=PROFILE, library=_library())
            self._mcap.add_metadata(METADATA_NAME, self.header.to_map())
            self._sync()
        except BaseException:
            self._file.close()
            raise

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (the chunk in progress is not counted until it is written)."""
        with self._lock:
            return self._file.tell() if not self._file.closed else self._closed_size

    def _channel(self, key: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            cls = self._types.get(key)
            sid = 0
            if cls is not None:
                sid = self._schemas.get(cls, 0)
                if not sid:
                    data = json.dumps(wire_json_schema(cls), separators=(",", ":")).encode()
                    sid = self._schemas[cls] = self._mcap.register_schema(f"hcbf.{cls.__name__}", SCHEMA_ENCODING, data)
            cid = self._channels[key] = self._mcap.register_channel(key, MESSAGE_ENCODING, sid, channel_metadata(cls))
            self._counts[cid] = 0
        return cid

    def write(self, key: str, payload: bytes | bytearray | memoryview, recv_ns: int | None = None) -> None:
        """Append one sample; ``recv_ns`` defaults to ``time.time_ns()`` now."""
        if not isinstance(key, str) or not key:
            raise ValueError(f"key must be a non-empty string, got {key!r}")
        if recv_ns is None:
            recv_ns = time.time_ns()
        elif isinstance(recv_ns, bool) or not isinstance(recv_ns, int) or not 0 <= recv_ns < 1 << 64:
            raise ValueError(f"recv_ns must be an int >= 0, got {recv_ns!r}")
        data = bytes(payload)
        stamp = source_stamp(data)
        with self._lock:
            if self._file.closed:
                raise ValueError(f"recording {self.path} is closed")
            cid = self._channel(key)
            seq = self._counts[cid]
            self._counts[cid] = seq + 1
            self._mcap.add_message(cid, log_time=recv_ns, data=data, publish_time=recv_ns if stamp is None else stamp,
                                   sequence=seq & 0xFFFFFFFF)
            self.records += 1
            self._pending += 1
            self._maybe_sync()

    def _maybe_sync(self) -> None:
        if self.fsync_interval_s is not None and self._pending and time.monotonic() - self._last_sync >= self.fsync_interval_s:
            self._mcap.flush()  # close the chunk in progress and write it
            self._sync()

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())
        self._pending = 0
        self._last_sync = time.monotonic()

    def maybe_flush(self) -> None:
        """Write and ``fsync`` the chunk in progress if ``fsync_interval_s`` has passed (idle writers)."""
        with self._lock:
            if not self._file.closed:
                self._maybe_sync()

    def flush(self) -> None:
        """Close the chunk in progress and force everything written so far to disk."""
        with self._lock:
            if not self._file.closed:
                self._mcap.flush()
                self._sync()

    def close(self) -> None:
        """Write the last chunk, the summary and the index, ``fsync`` and close; idempotent."""
        with self._lock:
            if self._file.closed:
                return
            try:
                self._mcap.finish()
                self._sync()
            finally:
                self._closed_size = self._file.tell()
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._file.closed

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------- reading


def _op_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"opcode {opcode:#x}"


def _is_complete(f: io.BufferedReader, size: int) -> bool:
    """The file ends with an MCAP footer record and the closing magic."""
    if size < 2 * len(MAGIC) + _FOOTER_RECORD:
        return False
    f.seek(size - len(MAGIC) - _FOOTER_RECORD)
    tail = f.read(_FOOTER_RECORD + len(MAGIC))
    f.seek(0)
    return tail[-len(MAGIC):] == MAGIC and tail[0] == Opcode.FOOTER and struct.unpack_from("<Q", tail, 1)[0] == 20


def _not_mcap(path: Path, start: bytes) -> RecordingError:
    from shared.recording_v1 import is_v1

    if not start:
        return RecordingError(f"{path} is empty, not an hcbf recording")
    if is_v1(path):
        return RecordingError(
            f"{path} is a version-1 hcbf recording (the concatenated-msgpack format used before MCAP); "
            f"convert it once with: hcbf record convert {path} NEW.mcap"
        )
    if MAGIC.startswith(start):
        return RecordingError(f"{path} is not an hcbf recording (no complete MCAP header)")
    return RecordingError(f"{path} is not an hcbf recording (not an MCAP file)")


class _Scanner:
    """Top-level MCAP records in file order, with the offset where each starts."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = open(path, "rb")  # noqa: SIM115 - closed by close()
        try:
            self.size = os.fstat(self._file.fileno()).st_size
            start = self._file.read(len(MAGIC))
            if start != MAGIC:
                raise _not_mcap(path, start)
            self._file.seek(0)
            self.complete = _is_complete(self._file, self.size)
            self._file.seek(len(MAGIC))
        except BaseException:
            self._file.close()
            raise
        self.offset = len(MAGIC)
        #: Set when the scan stopped at an unfinished or unreadable tail of an incomplete file.
        self.truncated_at: int | None = None

    def records(self) -> Iterator[tuple[int, Any]]:
        """(offset, parsed record) until DataEnd; Chunk records are yielded whole."""
        while True:
            off = self.offset
            head = self._file.read(9)
            if len(head) < 9:
                self._end(off, "record header")
                return
            opcode, length = head[0], struct.unpack_from("<Q", head, 1)[0]
            if length > _MAX_RECORD or off + 9 + length > self.size:
                self._end(off, f"{_op_name(opcode)} record of {length} B")
                return
            body = self._file.read(length)
            self.offset = off + 9 + length
            try:
                rec = self._parse(opcode, body)
            except Exception as exc:  # noqa: BLE001 - anything the parsers raise on bad bytes
                self._end(off, f"{_op_name(opcode)} record ({type(exc).__name__}: {str(exc)[:80]})")
                return
            if opcode == Opcode.DATA_END:
                return
            if rec is not None:
                yield off, rec

    @staticmethod
    def _parse(opcode: int, body: bytes) -> Any:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.CHUNK:
            return Chunk.read(stream)
        if opcode == Opcode.MESSAGE:
            return Message.read(stream, len(body))
        if opcode == Opcode.CHANNEL:
            return Channel.read(stream)
        if opcode == Opcode.SCHEMA:
            return Schema.read(stream)
        if opcode == Opcode.METADATA:
            return Metadata.read(stream)
        if opcode == Opcode.HEADER:
            return Header.read(stream)
        return None  # indexes, attachments, ...: not needed to read the messages in order

    def _end(self, off: int, what: str) -> None:
        """The scan cannot go on at ``off``: the end of an unfinished file, else corruption."""
        if self.complete:
            raise RecordingError(f"{self.path}: unreadable {what} at byte {off} (file has its footer: corrupt recording)")
        self.truncated_at = off

    def fail(self, off: int, why: str) -> None:
        """A whole record at ``off`` made no sense (bad chunk CRC, unknown channel, ...)."""
        if self.complete:
            raise RecordingError(f"{self.path}: {why} at byte {off}: corrupt recording")
        self.truncated_at = off

    def close(self) -> None:
        self._file.close()


class Recording:
    """An open recording: ``header`` checked on open, iterate once for the records."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._scan = _Scanner(self.path)
        self.profile = ""
        self.library = ""
        self._topics: dict[int, str] = {}
        self.messages = 0
        try:
            self._it = self._scan.records()
            self.header = self._read_header()
        except BaseException:
            self._scan.close()
            raise
        self._records = self._iter()

    def _read_header(self) -> RecordingHeader:
        for off, rec in self._it:
            if isinstance(rec, Header):
                self.profile, self.library = rec.profile, rec.library
            elif isinstance(rec, Channel):
                self._topics[rec.id] = rec.topic
            elif isinstance(rec, Metadata) and rec.name == METADATA_NAME:
                return self._check_header(rec.metadata, off)
            elif isinstance(rec, (Chunk, Message)):
                break
        if self._scan.truncated_at is not None:
            raise RecordingError(f"{self.path} is not an hcbf recording (no complete header)")
        raise RecordingError(f"{self.path} is an MCAP file but not an hcbf recording (no {METADATA_NAME!r} metadata first)")

    def _check_header(self, md: dict[str, str], off: int) -> RecordingHeader:
        where = f"{self.path}: {METADATA_NAME} metadata at byte {off}"
        if md.get("format") != FORMAT:
            raise RecordingError(f"{where}: format must be {FORMAT!r}, got {md.get('format')!r}")
        if md.get("version") != str(VERSION):
            raise RecordingError(f"{self.path}: unsupported recording version {md.get('version')!r} (this code reads {VERSION})")
        cell, created, wire = md.get("cell"), md.get("created_ns", ""), md.get("wire_schema", "")
        if not cell:
            raise RecordingError(f"{where}: 'cell' must be a non-empty string, got {cell!r}")
        if not created.isdigit():
            raise RecordingError(f"{where}: 'created_ns' must be an int >= 0, got {created!r}")
        return RecordingHeader(cell=cell, created_ns=int(created), wire_schema=int(wire) if wire.isdigit() else 0)

    def _messages(self, off: int, records: Iterable[Any]) -> Iterator[Record]:
        for rec in records:
            if isinstance(rec, Channel):
                self._topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                topic = self._topics.get(rec.channel_id)
                if topic is None:
                    raise RecordingError(f"{self.path}: message on unknown channel {rec.channel_id} in the record at byte {off}")
                self.messages += 1
                yield Record(topic, rec.log_time, rec.data)

    def _chunk(self, off: int, chunk: Chunk) -> Iterator[Any]:
        """The records of a chunk, parsed one at a time (a replay's clock does not stall on a
        whole chunk); decompression and the CRC check cover the whole chunk before the first."""
        try:
            stream, length = get_chunk_data_stream(chunk, validate_crc=True)
        except Exception as exc:  # noqa: BLE001 - bad CRC, bad compression
            self._scan.fail(off, f"unreadable chunk ({type(exc).__name__}: {str(exc)[:80]})")
            return
        while stream.count < length:
            try:
                opcode, rlen = stream.read1(), stream.read8()
                if opcode == Opcode.MESSAGE:
                    rec: Any = Message.read(stream, rlen)
                elif opcode == Opcode.CHANNEL:
                    rec = Channel.read(stream)
                else:  # schemas and anything newer: not needed to read the messages
                    stream.read(rlen)
                    continue
            except Exception as exc:  # noqa: BLE001 - a CRC-valid chunk with bad records
                self._scan.fail(off, f"unreadable record in the chunk ({type(exc).__name__}: {str(exc)[:80]})")
                return
            yield rec

    def _iter(self) -> Iterator[Record]:
        try:
            for off, rec in self._it:
                if isinstance(rec, Chunk):
                    yield from self._messages(off, self._chunk(off, rec))
                    if self._scan.truncated_at is not None:
                        break
                elif isinstance(rec, (Message, Channel)):
                    yield from self._messages(off, [rec])
            at = self._scan.truncated_at
            if at is not None:
                msg = (
                    f"{self.path}: incomplete recording (no MCAP footer: the recorder was killed or crashed); "
                    f"read {self.messages} messages up to byte {at}, the {self._scan.size - at} bytes after it "
                    f"(an unfinished chunk or record) skipped"
                )
                log.warning(msg)
                warnings.warn(msg, RecordingTruncatedWarning, stacklevel=3)
        finally:
            self._scan.close()

    def __iter__(self) -> Iterator[Record]:
        return self._records

    def close(self) -> None:
        self._records.close()
        self._scan.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a recording; raises :class:`RecordingError` at once if it has no valid header.

    Iterating yields :class:`Record` s in file (receive) order. A recording without its MCAP
    footer (recorder killed) is read to its last complete chunk, then a
    :class:`RecordingTruncatedWarning` (also logged) says how many bytes were skipped from
    which offset. Corruption in a complete file raises :class:`RecordingError` naming the byte
    offset; a version-1 file raises one naming ``hcbf record convert``.
    """
    return Recording(path)


def read_recording(path: str | os.PathLike[str]) -> Iterator[Record]:
    """The records of the recording at ``path`` (see :func:`open_recording`).

    The header is checked before this returns, so a file that is not a recording fails here,
    not at the first ``next()``.
    """
    return iter(Recording(path))
