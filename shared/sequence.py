"""One publisher per key: a second one shows up as sequence numbers that stop advancing.

Zenoh's ``source_info`` is written by the sender, and the ACL admits everyone holding a key's
certificate, so a stolen perception certificate can put ``BodyParts`` next to the real
perception. Two publishers on one key cannot both keep the numbers advancing: one of them is
always behind. :class:`SequenceGuard` admits a message only if its ``header.seq`` advances over
the last admitted one; a number that restarts is allowed once after a new *instance token* of
the publishing service appeared (``hcbf/<cell>/alive/<service>/<zid>``: a restarted service).
A non-advancing number is counted as ``interleaved`` and forgets the last number (so the
remaining publisher re-anchors once the other is gone); the consumer decides what to do with
``interleaved_recently`` (the safety service stops for ``second_publisher_hold_s``).
"""

from __future__ import annotations

import threading

__all__ = ["SequenceGuard"]


class SequenceGuard:
    """Admission by advancing sequence numbers; thread-safe, reads no clock."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._last: int | None = None
        self._instances: set[str] = set()
        self._restart_allowed = False
        self.interleaved = 0
        self.last_interleaved_ns: int | None = None

    def token_changed(self, key: str, alive: bool) -> None:
        """A publisher instance token appeared or went away; a new one may restart the numbers."""
        with self._lock:
            if alive and key not in self._instances:
                self._restart_allowed = True
            (self._instances.add if alive else self._instances.discard)(key)

    def admit(self, seq: int, now_ns: int) -> bool:
        with self._lock:
            if self._last is not None and seq <= self._last:
                if not self._restart_allowed:
                    self.interleaved += 1
                    self.last_interleaved_ns = now_ns
                    self._last = None
                    return False
            self._restart_allowed = False
            self._last = seq
            return True

    def interleaved_recently(self, now_ns: int, hold_s: float) -> bool:
        last = self.last_interleaved_ns
        return last is not None and (now_ns - last) / 1e9 < hold_s
