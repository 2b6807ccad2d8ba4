"""Which qdot_safe may reach the shaping stage: source, safety liveliness, sequence, clocks.

Pure bookkeeping (no transport, no clock reads), used on the thread that decodes commands.
Rules, in order (the first that fails names the rejection; see ``GateRejectKind``):

* ``source``: the command says it comes from the safety service;
* ``token``: exactly one safety *instance* token (``hcbf/<cell>/alive/safety/<zid>``, one per
  safety session) is alive. None means no safety service runs (whoever publishes is not one);
  more than one means two safety services (or an impostor) would drive one arm. Per-session
  keys because Zenoh merges tokens: two sessions declaring the same key through a router are
  reported as ONE token, and it disappears only when the last goes
  (``tests/integration/test_bus.py::test_liveliness_tokens_on_one_key_are_merged``), so a
  count of ``alive/safety`` could never see a second safety service;
* ``seq``: the header sequence number advances. It may restart (e.g. from 0) only in a new
  *token epoch*: after the safety token went away and came back (a restarted safety service).
  A number that does not advance within one epoch is what two interleaved publishers (or a
  replay) produce: ``interleaved``, which the bridge latches as a fault (brake, report, wait for
  the operator) instead of merely dropping the message;
* clocks: ``state_stamp_ns`` (the RobotState the command was computed from, stamped by this
  bridge) must not lie in this bridge's future; the safety host's ``header.stamp_ns`` must be
  within ``max_command_delay_s`` of this bridge's wall clock either way (a coarse second guard:
  the real age check is the state stamp's, at the point of use).

The clock offset (safety host minus bridge) is estimated NTP-style from the samples with the
shortest round trip ``t4 - t1`` (state stamped at t1 by the bridge, command stamped at t3 by
safety, received at t4 by the bridge): ``offset = t3 - (t1 + t4) / 2``, error within
``(t4 - t1) / 2``.
"""

from __future__ import annotations

import threading
from collections import deque
from enum import StrEnum

from shared.reason import Reason

__all__ = ["ClockOffset", "CommandGate", "GateRejectKind"]


class GateRejectKind(StrEnum):
    """Which admission rule a qdot_safe failed (module docstring; the keys of ``rejected``)."""

    SOURCE = "source"
    TOKEN = "token"
    INTERLEAVED = "interleaved"
    FUTURE_STATE = "future_state"
    LATE = "late"
    FUTURE = "future"


class ClockOffset:
    """Safety-host clock minus bridge clock (s), from the best of the last ``window`` samples."""

    def __init__(self, window: int = 128) -> None:
        self._samples: deque[tuple[int, int]] = deque(maxlen=window)

    def add(self, t1_state_ns: int, t3_command_ns: int, t4_recv_ns: int) -> None:
        rtt = t4_recv_ns - t1_state_ns
        if t1_state_ns <= 0 or rtt < 0:
            return
        self._samples.append((rtt, t3_command_ns - (t1_state_ns + t4_recv_ns) // 2))

    @property
    def offset_s(self) -> float:
        if not self._samples:
            return 0.0
        return min(self._samples)[1] / 1e9


class CommandGate:
    """Admission rules for qdot_safe (module docstring). Thread-safe."""

    def __init__(self, require_token: bool = True, max_command_delay_s: float = 0.25) -> None:
        self.require_token = require_token
        self.max_command_delay_ns = int(max_command_delay_s * 1e9)
        self._lock = threading.Lock()
        self._alive_keys: set[str] = set()
        self._anonymous = 0  # token_changed() without a key (tests, the adversarial suite)
        self._epoch_key: str | None = None
        self.epoch = 0
        self._last_seq: int | None = None
        self._last_epoch = -1
        self.clock = ClockOffset()
        #: Rejections by kind (``GateRejectKind`` values).
        self.rejected: dict[str, int] = {}

    @property
    def tokens(self) -> int:
        """How many safety instance tokens are alive now."""
        return len(self._alive_keys) + self._anonymous

    def token_changed(self, alive: bool, key: str = "") -> None:
        """The safety instance token ``key`` appeared (``True``) or went away.

        A key is alive or not (a repeated report changes nothing); without a key every call
        counts as one token more or less. A new epoch (sequence numbers may restart) begins
        when exactly one token is alive and it is not the one of the current epoch.
        """
        with self._lock:
            before = self.tokens
            if key:
                (self._alive_keys.add if alive else self._alive_keys.discard)(key)
            else:
                self._anonymous = max(0, self._anonymous + (1 if alive else -1))
            if self.tokens == 1:
                current = next(iter(self._alive_keys)) if self._alive_keys else ""
                if before == 0 or current != self._epoch_key:
                    self.epoch += 1
                    self._epoch_key = current

    def admit(
        self, source: str, seq: int, stamp_ns: int, state_stamp_ns: int, wall_now_ns: int
    ) -> Reason[GateRejectKind] | None:
        """None if the command may be used, else why not."""
        with self._lock:
            why = self._check(source, seq, stamp_ns, state_stamp_ns, wall_now_ns)
            if why is not None:
                self.rejected[why.kind.value] = self.rejected.get(why.kind.value, 0) + 1
                return why
            self._last_seq, self._last_epoch = seq, self.epoch
            if state_stamp_ns > 0:
                self.clock.add(state_stamp_ns, stamp_ns, wall_now_ns)
            return None

    def _check(
        self, source: str, seq: int, stamp_ns: int, state_stamp_ns: int, wall_now_ns: int
    ) -> Reason[GateRejectKind] | None:
        if source != "safety":
            return Reason(GateRejectKind.SOURCE, f"qdot_safe from a non-safety source ({source!r})")
        if self.require_token and self.tokens != 1:
            if self.tokens == 0:
                return Reason(GateRejectKind.TOKEN, "no safety liveliness token is alive: qdot_safe not from a running safety service")
            return Reason(GateRejectKind.TOKEN, f"{self.tokens} safety liveliness tokens are alive: refusing commands while more than one safety service runs")
        if self._last_seq is not None and self._last_epoch == self.epoch and seq <= self._last_seq:
            return Reason(GateRejectKind.INTERLEAVED, (
                f"qdot_safe sequence went from {self._last_seq} to {seq} without a safety restart: "
                "a second publisher (or a replay) on qdot_safe"
            ))
        if state_stamp_ns > wall_now_ns + 1_000_000:
            return Reason(GateRejectKind.FUTURE_STATE, f"state_stamp_ns lies {(state_stamp_ns - wall_now_ns) / 1e9:.3f} s in this bridge's future")
        if self.max_command_delay_ns > 0:
            delay = wall_now_ns - stamp_ns
            if delay > self.max_command_delay_ns:
                return Reason(GateRejectKind.LATE, f"qdot_safe {delay / 1e9:.3f} s old on arrival by the wall clocks (> {self.max_command_delay_ns / 1e9} s)")
            if -delay > self.max_command_delay_ns:
                return Reason(GateRejectKind.FUTURE, f"qdot_safe stamped {-delay / 1e9:.3f} s in the future by the wall clocks (> {self.max_command_delay_ns / 1e9} s)")
        return None
