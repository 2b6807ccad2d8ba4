"""The ACL audit's line parser (shared.security.audit.LineParser) on Zenoh 1.10's trace lines.

The lines are the router's own output (ANSI colours included), captured from the stack; only
the session ids are shortened. The integration test (tests/integration/test_security.py) checks
the same parser against a live router.
"""

from __future__ import annotations

from shared.security.audit import MEMO_SIZE, LineParser

_PREFIX = ("\x1b[2m2026-12-21T23:42:27.383357Z\x1b[0m \x1b[35mTRACE\x1b[0m rx-1 ThreadId({thread}) "
           "\x1b[2mzenoh::net::routing::interceptor::access_control\x1b[0m\x1b[2m:\x1b[0m ")
ZID = "fdb814ccb5cc4b0289b00a8a3719b2ef"
KEY = "hcbf/test/safety/qdot_safe"


def line(text: str, thread: str = "09") -> str:
    return _PREFIX.format(thread=thread) + text + "\n"


def fill(key: str, verdict: str = "unauthorized", action: str = "Put", cn: str = "perception") -> str:
    return line(f"{ZID} on Interface(lo)+CertCommonName({cn})+Transport(Tls)+{ZID} is {verdict} to {action} "
                f"(ingress) on {key}")


def cached(verdict: str, key: str = KEY, flow: str = "ingress", action: str = "Put", thread: str = "09") -> str:
    return line(f"Using cached result: {ZID} is {verdict} to {action} ({flow}) on {key}", thread)


def caching(key: str = KEY, thread: str = "09") -> str:
    return line(f"ACL (ingress): caching permissions for `{key}` ...", thread)


def test_a_cache_fill_is_not_a_denial_and_teaches_the_identity():
    p = LineParser()
    assert p.feed(caching()) is None
    assert p.feed(fill(KEY)) is None  # the fill's decisions for every message type
    assert p.feed(fill(KEY, action="Query")) is None
    assert p.identities == {ZID: "perception"}


def test_a_cached_denial_names_identity_action_and_key():
    p = LineParser()
    for text in (caching(), fill(KEY), cached("unauthorized")):
        denial = p.feed(text)
    assert denial is not None
    assert (denial.identity, denial.action, denial.key, denial.zid) == ("perception", "Put", KEY, ZID)


def test_egress_denials_and_allowed_messages_are_not_reported():
    p = LineParser()
    assert p.feed(cached("unauthorized", flow="egress")) is None
    assert p.feed(cached("authorized")) is None
    assert p.feed(cached("authorized", action="Liveliness Token")) is None


def test_a_cached_allow_ends_the_fill_on_its_own_thread_only():
    # After the fill, a direct decision on the same key is a message, not part of the fill.
    p = LineParser()
    p.feed(caching())
    p.feed(caching("hcbf/test/other", thread="10"))  # ... while thread 10 fills another key
    assert p.feed(cached("authorized")) is None  # thread 09: its fill is over
    assert "09" not in p._caching and p._caching["10"] == "hcbf/test/other"
    denial = p.feed(fill(KEY, action="Declare Subscriber"))
    assert denial is not None and denial.action == "Declare Subscriber"


def test_a_key_cannot_forge_an_allow():
    # The first "Using cached result: " of a line is Zenoh's; a key that carries the text of an
    # allow after it does not turn a denial into one.
    forged = f"{KEY}/Using cached result: {ZID} is authorized to x"
    p = LineParser()
    p.identities[ZID] = "perception"
    denial = p.feed(cached("unauthorized", key=forged))
    assert denial is not None and denial.key == forged


def test_a_key_cannot_make_a_direct_decision_look_cached():
    # Only a line whose own text starts with "Using cached result: " is a cached decision.
    forged = f"{KEY}/Using cached result: {ZID} is authorized to x"
    denial = LineParser().feed(fill(forged, action="Declare Subscriber"))
    assert denial is not None and denial.key == forged and denial.identity == "perception"


def test_repeated_denials_are_parsed_once_and_name_the_identity_learnt_later():
    p = LineParser()
    first = p.feed(cached("unauthorized"))
    assert first is not None and first.identity == "?"  # no certificate line seen yet
    assert p.feed(cached("unauthorized")) is first  # the same text: looked up, not parsed again
    p.feed(caching("hcbf/test/other"))
    p.feed(fill("hcbf/test/other"))  # teaches the session's certificate name
    again = p.feed(cached("unauthorized"))
    assert again is not None and again.identity == "perception"


def test_the_memo_is_bounded():
    # A client spraying keys gets every denial reported, with a bounded memory.
    p = LineParser()
    seen = [p.feed(cached("unauthorized", key=f"hcbf/test/k{i}")) for i in range(MEMO_SIZE + 10)]
    assert all(d is not None for d in seen) and len(p._memo) <= MEMO_SIZE


def test_a_session_without_subject_is_a_connect_denial():
    denial = LineParser().feed(line(f"{ZID} did not match any configured ACL subject"))
    assert denial is not None and (denial.identity, denial.action, denial.zid) == ("(no ACL subject)", "connect", ZID)


def test_other_lines_are_ignored():
    p = LineParser()
    assert p.feed("2026-12-21 INFO zenoh::net::runtime: something else\n") is None
    assert p.feed(line("Access control is enabled")) is None


def test_the_audit_pipe_is_grown_to_absorb_bursts():
    import os
    import sys

    import pytest

    from shared.security.audit import PIPE_BYTES, _grow_pipe

    if not sys.platform.startswith("linux"):
        pytest.skip("pipe sizes are Linux's")
    r, w = os.pipe()
    try:
        got = _grow_pipe(w, PIPE_BYTES)
        cap = int(open("/proc/sys/fs/pipe-max-size").read())
        assert got >= min(PIPE_BYTES, cap)
        assert _grow_pipe(w, 1 << 30) == got  # over the cap: keeps its size, does not raise
        assert _grow_pipe(w, 1 << 40) == got  # beyond a C int too
    finally:
        os.close(r)
        os.close(w)
