"""shared.health (loop health records, deadline misses) and shared.sequence (one publisher per key)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from shared.health import Health, HealthError
from shared.sequence import SequenceGuard


def _health(**kw) -> Health:
    base = dict(service="safety", pid=1, ticks=10, deadline_misses=2, tick_errors=0, period_s=0.004,
                max_lateness_ms=3.5, rss_mb=120.0)
    base.update(kw)
    return Health(**base)


def test_health_round_trip_and_bad_replies_name_the_field():
    h = _health()
    assert Health.from_json(h.to_json()) == h
    data = json.loads(h.to_json())
    for field, bad in (("deadline_misses", -1), ("ticks", 1.5), ("rss_mb", float("nan")), ("service", 3),
                       ("period_s", True)):
        with pytest.raises(HealthError, match=field):
            Health.from_json(json.dumps({**data, field: bad}).encode())
    with pytest.raises(HealthError, match="lacks field 'pid'"):
        Health.from_json(json.dumps({k: v for k, v in data.items() if k != "pid"}).encode())
    with pytest.raises(HealthError, match="not JSON"):
        Health.from_json(b"\xff\x00")
    with pytest.raises(HealthError, match="exceeds"):
        Health.from_json(b" " * 5000)



def test_paced_loop_counts_a_tick_that_starts_more_than_one_period_late(monkeypatch):
    """Service.run's definition: due time t0 + k * period; a tick starting > 1 period after it
    is one miss (a stall of any length counts once: the schedule is re-based after it)."""
    import shared.service as service_mod
    from shared.service import Service

    clock = [0]
    monkeypatch.setattr(service_mod.time, "monotonic_ns", lambda: clock[0])
    durations = iter([0.001, 0.001, 0.025, 0.001, 0.001, 0.5, 0.001, 0.001] + [0.001] * 3)

    class Fake(Service):
        name = "fake"

        @property
        def period_s(self) -> float:
            return 0.01

        def setup(self, bus, keys):
            pass

        def tick(self, now_ns):
            clock[0] += int(next(durations) * 1e9)
            if self.ticks >= 10:
                self.stop_event.set()

        def idle(self, timeout_s):
            clock[0] += int(timeout_s * 1e9)

    class Cfg:
        class bus:
            cell = "c"
        rate_hz = 100.0

    class NoBus:
        zid = "ab"

        def declare_liveliness(self, key):
            pass

        def serve(self, key, reply):
            self.reply = reply

    bus = NoBus()
    svc = Fake(Cfg())
    svc.run(bus)
    # tick 3 starts 15 ms late (> 10 ms: a miss); the 0.5 s stall: tick 6 starts 490 ms late
    # (one miss; then re-based, so the ticks after it are on time)
    assert svc.deadline_misses == 2
    assert svc.max_lateness_ns == pytest.approx(0.49e9, rel=1e-3)
    h = Health.from_json(bus.reply())
    assert h.deadline_misses == 2 and h.ticks == svc.ticks and h.service == "fake"


def test_a_short_idle_sleeps_and_a_long_one_ends_on_the_stop_event(monkeypatch):
    """Service.idle: up to SHORT_IDLE_S a plain sleep (cheaper than Event.wait at 1 kHz; the loop
    sees the stop event at its next tick); longer waits end as soon as the stop event is set."""
    import shared.service as service_mod
    from shared.service import SHORT_IDLE_S, Service

    svc = Service.__new__(Service)
    svc.stop_event = threading.Event()
    slept, waited = [], []
    monkeypatch.setattr(service_mod.time, "sleep", slept.append)
    monkeypatch.setattr(svc.stop_event, "wait", waited.append)
    svc.idle(0.001)
    svc.idle(SHORT_IDLE_S)
    svc.idle(0.004)
    assert slept == [0.001, SHORT_IDLE_S] and waited == [0.004]


def test_sequence_guard_detects_a_second_publisher_and_allows_a_restart_after_a_new_instance():
    g = SequenceGuard()
    assert all(g.admit(s, 0) for s in (0, 1, 2))
    assert not g.admit(2, 5) and g.interleaved == 1  # a number that does not advance
    assert g.interleaved_recently(5 + 10**8, 0.5) and not g.interleaved_recently(5 + 10**9, 0.5)
    assert g.admit(900, 6)  # forgotten after a conflict: the next one re-anchors
    assert not g.admit(3, 7)  # the other publisher again
    # a restarted perception: new instance token -> its numbers may start again, once
    g.admit(10, 8)
    g.token_changed("hcbf/c/alive/perception/aa", True)
    assert g.admit(0, 9) and g.admit(1, 9)
    assert not g.admit(0, 10)
    g.token_changed("hcbf/c/alive/perception/aa", True)  # the same token again: no new restart
    g.admit(5, 11)
    assert not g.admit(0, 12)


def test_wire_md_acl_table_is_the_generated_one():
    from shared.security.acl import markdown_table

    text = (Path(__file__).resolve().parents[2] / "docs" / "wire.md").read_text()
    assert markdown_table() in text, "regenerate the table: python -c 'from shared.security.acl import markdown_table; print(markdown_table())'"
