"""Bus recordings: an append-only msgpack stream of (key, receive time, exact wire payload).

Used by the perception ``replay`` source and by ``hcbf record`` / ``hcbf replay``. The format
(version 1) is a plain concatenation of msgpack objects, readable by any msgpack library::

    {"format": "hcbf-recording", "version": 1, "cell": "cell1", "created_ns": 1712...}  # header
    {"key": "hcbf/cell1/robot/state", "recv_ns": 1712..., "payload": <bin>}            # records
    {"key": "hcbf/cell1/perception/body_parts", "recv_ns": 1712..., "payload": <bin>}
    ...

* ``cell`` is the cell the recorder listened to (``Keys(cell)`` gives the keys to look for).
* ``recv_ns`` is ``time.time_ns()`` when the recorder received the sample (the message's own
  ``header.stamp_ns`` is inside the payload).
* ``payload`` is the exact bytes that travelled on the bus (msgpack ``bin``), not re-encoded:
  a recording can hold messages that the current code would reject, and a replay decodes (and
  validates) them like any subscriber would.
* Readers ignore unknown fields of a record or header (so a version-1 writer may add some);
  a different ``version`` is rejected.

Writing and durability (:class:`RecordingWriter`): the file is opened unbuffered and every
record is packed first and handed to the OS in a single ``write`` call, so a process killed
at any moment (SIGKILL included) leaves a file that ends on a record boundary, or at worst
(a kill during a partial write, e.g. a full disk) with one truncated last record, which
:func:`read_recording` detects and skips with a warning. Data in the OS page cache survives
the death of the process but not of the machine: ``fsync`` runs at most every
``fsync_interval_s`` (default 1 s; checked when writing, so an idle writer syncs on its next
write) and on :meth:`~RecordingWriter.close`; ``None`` syncs only on close.

Example::

    with RecordingWriter("run1.hcbfrec", cell="cell1") as rec:
        rec.write(keys.body_parts, payload)            # recv_ns = time.time_ns()
    for r in read_recording("run1.hcbfrec"):
        msg = decode(r.payload, keys.message_type_for(r.key))
"""

from __future__ import annotations

import logging
import os
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import msgpack

from shared.wire import MAX_PAYLOAD_BYTES, Keys

__all__ = [
    "FORMAT",
    "VERSION",
    "Record",
    "RecordingError",
    "RecordingHeader",
    "RecordingTruncatedWarning",
    "RecordingWriter",
    "open_recording",
    "read_recording",
]

log = logging.getLogger(__name__)

FORMAT = "hcbf-recording"
VERSION = 1

_CHUNK = 1 << 16
#: Largest object the reader buffers: a record holds at most one wire payload (<= 1 MiB) plus
#: a short key; anything bigger is corruption, not data.
_MAX_OBJECT = MAX_PAYLOAD_BYTES + 64 * 1024
#: Largest key accepted (the codec's key names are <= 256 characters; be generous).
_MAX_KEY = 1024


class RecordingError(ValueError):
    """The file is not a (readable) hcbf recording; the message says where and why."""


class RecordingTruncatedWarning(UserWarning):
    """The last record of a recording was cut short (writer killed mid-write) and skipped."""


class Record(NamedTuple):
    """One recorded sample."""

    key: str
    #: ``time.time_ns()`` when the recorder received the sample.
    recv_ns: int
    #: The exact wire payload.
    payload: bytes


@dataclass(frozen=True)
class RecordingHeader:
    """The first object of a recording."""

    cell: str
    created_ns: int
    version: int = VERSION
    format: str = FORMAT

    def to_map(self) -> dict[str, Any]:
        return {"format": self.format, "version": self.version, "cell": self.cell, "created_ns": self.created_ns}


def _pack(obj: dict[str, Any]) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


class RecordingWriter:
    """Append records to a new recording file; a context manager, safe to share between threads.

    ``RecordingWriter(path, cell)`` creates ``path`` (``FileExistsError`` if it exists, unless
    ``overwrite=True``: a recording is never clobbered by accident) and writes the header.
    See the module docstring for the durability guarantees.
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
        Keys(cell)  # ValueError for a cell that is not one key-expression chunk
        if fsync_interval_s is not None and not fsync_interval_s >= 0:
            raise ValueError(f"fsync_interval_s must be >= 0 or None, got {fsync_interval_s!r}")
        self.path = Path(path)
        self.header = RecordingHeader(cell=cell, created_ns=time.time_ns() if created_ns is None else int(created_ns))
        self.fsync_interval_s = fsync_interval_s
        self.records = 0
        self.bytes_written = 0
        self._lock = threading.Lock()
        self._file = open(self.path, "wb" if overwrite else "xb", buffering=0)  # noqa: SIM115
        self._last_sync = time.monotonic()
        try:
            self._write_raw(_pack(self.header.to_map()))
        except BaseException:
            self._file.close()
            raise

    def _write_raw(self, data: bytes) -> None:
        # One write call per record. A raw FileIO write to a regular file writes everything
        # unless the disk is full or a signal interrupts it; finish the rest in that case.
        view = memoryview(data)
        while view:
            n = self._file.write(view)
            if n is None or n <= 0:  # pragma: no cover - non-blocking files only
                raise OSError(f"could not write to {self.path}")
            view = view[n:]
        self.bytes_written += len(data)

    def write(self, key: str, payload: bytes | bytearray | memoryview, recv_ns: int | None = None) -> None:
        """Append one record; ``recv_ns`` defaults to ``time.time_ns()`` now."""
        if not isinstance(key, str) or not key:
            raise ValueError(f"key must be a non-empty string, got {key!r}")
        if recv_ns is None:
            recv_ns = time.time_ns()
        elif isinstance(recv_ns, bool) or not isinstance(recv_ns, int) or recv_ns < 0:
            raise ValueError(f"recv_ns must be an int >= 0, got {recv_ns!r}")
        data = _pack({"key": key, "recv_ns": recv_ns, "payload": bytes(payload)})
        with self._lock:
            if self._file.closed:
                raise ValueError(f"recording {self.path} is closed")
            self._write_raw(data)
            self.records += 1
            if self.fsync_interval_s is not None and time.monotonic() - self._last_sync >= self.fsync_interval_s:
                self._sync()

    def _sync(self) -> None:
        os.fsync(self._file.fileno())
        self._last_sync = time.monotonic()

    def flush(self) -> None:
        """Force everything written so far to disk (``fsync``)."""
        with self._lock:
            if not self._file.closed:
                self._sync()

    def close(self) -> None:
        """``fsync`` and close; idempotent."""
        with self._lock:
            if self._file.closed:
                return
            try:
                self._sync()
            finally:
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._file.closed

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------- reading


def _unpacker() -> msgpack.Unpacker:
    return msgpack.Unpacker(
        raw=False,
        strict_map_key=True,
        max_buffer_size=_MAX_OBJECT + _CHUNK,  # one partial object + one chunk read ahead
        max_bin_len=_MAX_OBJECT,
        max_str_len=_MAX_OBJECT,
    )


def _check_header(obj: Any, path: Path) -> RecordingHeader:
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise RecordingError(f"{path} is not an hcbf recording (no {FORMAT!r} header)")
    version = obj.get("version")
    if version != VERSION or isinstance(version, bool):
        raise RecordingError(f"{path}: unsupported recording version {version!r} (this code reads {VERSION})")
    cell, created = obj.get("cell"), obj.get("created_ns")
    if not isinstance(cell, str) or not cell:
        raise RecordingError(f"{path}: header field 'cell' must be a non-empty string, got {cell!r}")
    if isinstance(created, bool) or not isinstance(created, int) or created < 0:
        raise RecordingError(f"{path}: header field 'created_ns' must be an int >= 0, got {created!r}")
    return RecordingHeader(cell=cell, created_ns=created)


def _check_record(obj: Any, offset: int, path: Path) -> Record:
    where = f"{path}: record at byte {offset}"
    if not isinstance(obj, dict):
        raise RecordingError(f"{where} is not a map (got {type(obj).__name__}): corrupt recording")
    key, recv_ns, payload = obj.get("key"), obj.get("recv_ns"), obj.get("payload")
    if not isinstance(key, str) or not key or len(key) > _MAX_KEY:
        raise RecordingError(f"{where}: 'key' must be a non-empty string, got {type(key).__name__}")
    if isinstance(recv_ns, bool) or not isinstance(recv_ns, int) or recv_ns < 0:
        raise RecordingError(f"{where}: 'recv_ns' must be an int >= 0, got {recv_ns!r}")
    if not isinstance(payload, bytes):
        raise RecordingError(f"{where}: 'payload' must be bytes (msgpack bin), got {type(payload).__name__}")
    return Record(key, recv_ns, payload)


class _Reader:
    """Incremental reader: the header is read (and checked) eagerly, records lazily."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._file = open(self.path, "rb")  # noqa: SIM115 - closed by close() / the generator
        self._unpacker = _unpacker()
        self._fed = 0  # bytes handed to the unpacker
        self._end = 0  # end of the last complete object
        self._eof = False
        try:
            first = self._next_object()
            if first is None:
                if self._fed == 0:
                    raise RecordingError(f"{self.path} is empty, not an hcbf recording")
                raise RecordingError(f"{self.path} is not an hcbf recording (no complete header)")
            self.header = _check_header(first[1], self.path)
        except BaseException:
            self.close()
            raise

    def _next_object(self) -> tuple[int, Any] | None:
        """(byte offset, object) of the next complete object, or None at the end."""
        # Offsets are tracked here: ``Unpacker.tell()`` also counts the bytes of a partial
        # object after ``OutOfData`` (msgpack 1.1/1.2), so it cannot say where that object began.
        offset = self._end
        while True:
            try:
                obj = self._unpacker.unpack()
            except msgpack.OutOfData:
                pass
            except (msgpack.FormatError, msgpack.StackError, ValueError, TypeError) as exc:
                raise RecordingError(
                    f"{self.path}: unreadable data at byte {offset} ({type(exc).__name__}: {str(exc)[:80]})"
                ) from None
            else:
                self._end = self._unpacker.tell()
                return offset, obj
            if self._eof:
                return None
            chunk = self._file.read(_CHUNK)
            if not chunk:
                self._eof = True
                continue
            try:
                self._unpacker.feed(chunk)
            except msgpack.BufferFull:
                raise RecordingError(
                    f"{self.path}: object at byte {offset} is larger than {_MAX_OBJECT} B: corrupt recording"
                ) from None
            self._fed += len(chunk)

    def records(self) -> Iterator[Record]:
        try:
            while True:
                item = self._next_object()
                if item is None:
                    break
                yield _check_record(item[1], item[0], self.path)
            end = self._end
            if end < self._fed:
                msg = (
                    f"{self.path}: truncated last record at byte {end} skipped "
                    f"({self._fed - end} of its bytes present; the writer was probably killed mid-write)"
                )
                log.warning(msg)
                warnings.warn(msg, RecordingTruncatedWarning, stacklevel=3)
        finally:
            self.close()

    def close(self) -> None:
        self._file.close()


class Recording:
    """An open recording: ``header`` checked on open, iterate once for the records."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._reader = _Reader(path)
        self.path = self._reader.path
        self.header: RecordingHeader = self._reader.header
        self._records = self._reader.records()

    def __iter__(self) -> Iterator[Record]:
        return self._records

    def close(self) -> None:
        self._records.close()
        self._reader.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a recording; raises :class:`RecordingError` at once if it has no valid header.

    Iterating yields :class:`Record` s in file order. A truncated last record (a writer
    killed mid-write) is skipped with a :class:`RecordingTruncatedWarning` (also logged):
    "truncated last record at byte N skipped". Corruption anywhere else raises
    :class:`RecordingError` naming the byte offset.
    """
    return Recording(path)


def read_recording(path: str | os.PathLike[str]) -> Iterator[Record]:
    """The records of the recording at ``path`` (see :func:`open_recording`).

    The header is checked before this returns, so a file that is not a recording fails here,
    not at the first ``next()``.
    """
    return iter(Recording(path))
