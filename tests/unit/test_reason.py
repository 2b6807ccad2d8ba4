"""Typed reasons: code branches on the kind; the text people read is the one it always was."""

from __future__ import annotations

from enum import StrEnum

from shared.reason import Reason


class Kind(StrEnum):
    A = "a thing"


def test_a_reason_reads_as_its_detail_or_its_kind():
    assert str(Reason(Kind.A)) == "a thing"
    assert str(Reason(Kind.A, "a thing happened")) == "a thing happened"
    assert Reason.noted(Kind.A, "3.07 s") == Reason(Kind.A, "a thing (3.07 s)")
    assert Reason(Kind.A).kind == "a thing"  # a StrEnum: counters keyed by the value still match

