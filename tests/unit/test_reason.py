"""Typed reasons: code branches on the kind; the text people read is the one it always was."""

from __future__ import annotations

import logging
from enum import StrEnum
from types import SimpleNamespace

from shared.bus import DropKind, Gate
from shared.reason import Reason
from shared.service import BadMessages, Inbox


class Kind(StrEnum):
    A = "a thing"


def test_a_reason_reads_as_its_detail_or_its_kind():
    assert str(Reason(Kind.A)) == "a thing"
    assert str(Reason(Kind.A, "a thing happened")) == "a thing happened"
    assert Reason.noted(Kind.A, "3.07 s") == Reason(Kind.A, "a thing (3.07 s)")
    assert Reason(Kind.A).kind == "a thing"  # a StrEnum: counters keyed by the value still match


def test_a_gate_reports_its_drops_by_kind_and_the_inbox_logs_what_it_did(caplog):
    seen = []
    gate = Gate(SimpleNamespace(max_bytes=10, max_rate_hz=1.0, burst=1.0), lambda kind, size: seen.append((kind, size)))
    assert not gate.admit(11, 0)
    assert gate.admit(5, 0) and not gate.admit(5, 0)
    assert seen == [(DropKind.OVERSIZE, 11), (DropKind.RATE, 5)]
    assert (gate.oversize, gate.rate_limited) == (1, 1)
    inbox = SimpleNamespace(_bad=BadMessages("svc", quiet_s=0.0), name="body_parts", key="hcbf/c/perception/body_parts")
    with caplog.at_level(logging.WARNING):
        Inbox._on_drop(inbox, DropKind.OVERSIZE, 11)
        Inbox._on_drop(inbox, DropKind.RATE, 5)
    assert "svc: oversize message dropped unread (1 so far): ValueError: 11 B on hcbf/c/perception/body_parts" in caplog.text
    assert "svc: flood: message dropped (rate limit) (2 so far)" in caplog.text
    assert inbox._bad.count("body_parts.dropped") == 2
