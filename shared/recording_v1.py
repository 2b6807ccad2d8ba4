"""The recording format before MCAP (version 1): read-only, for ``hcbf record convert``.

Version 1 was a plain concatenation of msgpack objects, a header then one map per sample::

    {"format": "hcbf-recording", "version": 1, "cell": "cell1", "created_ns": 1712...}  # header
    {"key": "hcbf/cell1/robot/state", "recv_ns": 1712..., "payload": <bin>}            # records
    ...

Nothing writes it any more (:mod:`shared.recording` writes MCAP). This module reads it, with
the same checks as before (a truncated last record is skipped with a
:class:`~shared.recording.RecordingTruncatedWarning`, corruption elsewhere raises
:class:`~shared.recording.RecordingError` naming the byte offset), so that old files can be
converted once with :func:`convert` (``hcbf record convert OLD NEW``): every record becomes
one MCAP message with the same key, receive time and payload bytes.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from shared.recording import MAGIC, Record, RecordingError, RecordingTruncatedWarning, RecordingWriter
from shared.wire import MAX_PAYLOAD_BYTES

__all__ = ["FORMAT", "VERSION", "V1Header", "convert", "is_v1", "open_v1", "read_v1"]

log = logging.getLogger(__name__)

FORMAT = "hcbf-recording"
VERSION = 1

_CHUNK = 1 << 16
#: Largest object the reader buffers: a record holds at most one wire payload (<= 1 MiB) plus
#: a short key; anything bigger is corruption, not data.
_MAX_OBJECT = MAX_PAYLOAD_BYTES + 64 * 1024
#: Largest key accepted (the codec's key names are <= 256 characters; be generous).
_MAX_KEY = 1024


@dataclass(frozen=True)
class V1Header:
    """The first object of a version-1 recording."""

    cell: str
    created_ns: int
    version: int = VERSION
    format: str = FORMAT


def is_v1(path: str | os.PathLike[str]) -> bool:
    """True if the file starts like a version-1 recording (a msgpack map naming the format)."""
    try:
        with open(path, "rb") as f:
            start = f.read(64)
    except OSError:
        return False
    # fixmap / map16 header, then the first key "format" and its value "hcbf-recording"
    return bool(start) and (0x80 <= start[0] <= 0x8F or start[0] == 0xDE) and b"format\xaehcbf-recording" in start


def _unpacker() -> msgpack.Unpacker:
    return msgpack.Unpacker(
        raw=False,
        strict_map_key=True,
        max_buffer_size=_MAX_OBJECT + _CHUNK,  # one partial object + one chunk read ahead
        max_bin_len=_MAX_OBJECT,
        max_str_len=_MAX_OBJECT,
    )


def _check_header(obj: Any, path: Path) -> V1Header:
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
    return V1Header(cell=cell, created_ns=created)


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


class V1Recording:
    """An open version-1 recording: ``header`` checked on open, iterate once for the records."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._reader = _Reader(path)
        self.path = self._reader.path
        self.header: V1Header = self._reader.header
        self._records = self._reader.records()

    def __iter__(self) -> Iterator[Record]:
        return self._records

    def close(self) -> None:
        self._records.close()
        self._reader.close()

    def __enter__(self) -> V1Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_v1(path: str | os.PathLike[str]) -> V1Recording:
    """Open a version-1 recording; :class:`RecordingError` at once if it has no valid header."""
    return V1Recording(path)


def read_v1(path: str | os.PathLike[str]) -> Iterator[Record]:
    """The records of the version-1 recording at ``path`` in file order."""
    return iter(V1Recording(path))


def convert(
    old: str | os.PathLike[str], new: str | os.PathLike[str], *, overwrite: bool = False
) -> tuple[int, bool]:
    """Rewrite the version-1 recording ``old`` as the MCAP recording ``new``.

    Same cell and creation time; every record becomes one message with the same key, receive
    time (``log_time``) and payload bytes, in the same order. Returns ``(messages, truncated)``:
    ``truncated`` is True when the old file's last record was cut short (it is left out, as
    every reader of the old format did, and a :class:`RecordingTruncatedWarning` is issued).
    ``new`` is never clobbered unless ``overwrite``; a failed conversion removes it.
    """
    with open(old, "rb") as f:
        if f.read(len(MAGIC)) == MAGIC:
            raise RecordingError(f"{old} is already an MCAP recording: nothing to convert")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingTruncatedWarning)
        src = open_v1(old)
        try:
            writer = RecordingWriter(new, src.header.cell, overwrite=overwrite,
                                     created_ns=src.header.created_ns, fsync_interval_s=None)
        except BaseException:
            src.close()
            raise
        try:
            with src, writer:
                for r in src:
                    writer.write(r.key, r.payload, r.recv_ns)
        except BaseException:
            Path(new).unlink(missing_ok=True)
            raise
    truncated = [w for w in caught if issubclass(w.category, RecordingTruncatedWarning)]
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return writer.records, bool(truncated)
