"""A service's loop health, answered on ``hcbf/<cell>/health/<service>`` (a Zenoh queryable).

Every :class:`shared.service.Service` serves one :class:`Health` record as JSON to any identity
the router lets query the cell (``monitor``, ``recorder``, ``operator``). It is diagnostics, not
control data: nothing on the control path reads it, so it lives outside the msgpack wire schema
(docs/wire.md, "Health queries") and needs no schema bump.

Deadline miss (the definition ``hcbf soak`` counts): the paced loop of ``Service.run`` gives
tick ``k`` the due time ``t0 + k * period`` (re-based after a stall of more than 10 periods, so a
resumed process does not burst). A tick that *starts* more than one period after its due time is
one miss. Ticks woken early by an input (the safety service wakes on each body-part frame) are
never late. A SIGSTOP of any length therefore counts as one miss (the first tick after it), and
a loop that is steadily slower than its rate counts one miss per tick once it is a period behind.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, fields

__all__ = ["Health", "HealthError", "rss_mb"]

#: Replies are tiny; anything larger is not a health record.
MAX_BYTES = 4096


class HealthError(ValueError):
    """A health reply that is not a valid :class:`Health` record (names the field)."""


@dataclass(frozen=True)
class Health:
    service: str
    pid: int
    ticks: int
    deadline_misses: int
    tick_errors: int
    period_s: float
    #: Largest start delay of a tick after its due time (ms) since the service started.
    max_lateness_ms: float
    #: Resident set size now (MiB), from /proc/self/statm (0 where there is no /proc).
    rss_mb: float

    def to_json(self) -> bytes:
        return json.dumps(asdict(self), sort_keys=True).encode()

    @classmethod
    def from_json(cls, payload: bytes) -> Health:
        if len(payload) > MAX_BYTES:
            raise HealthError(f"health reply of {len(payload)} B exceeds {MAX_BYTES} B")
        try:
            data = json.loads(payload)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise HealthError(f"health reply is not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise HealthError(f"health reply must be a JSON object, got {type(data).__name__}")
        values = {}
        for f in fields(cls):
            if f.name not in data:
                raise HealthError(f"health reply lacks field {f.name!r}")
            v = data[f.name]
            if f.type == "str":
                ok = isinstance(v, str)
            elif f.type == "int":
                ok = isinstance(v, int) and not isinstance(v, bool) and v >= 0
            else:
                ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            if not ok:
                raise HealthError(f"health field {f.name!r}: expected a non-negative finite {f.type}, got {v!r:.60}")
            values[f.name] = v
        return cls(**values)


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size of process ``pid`` in MiB (0.0 if /proc cannot tell)."""
    try:
        with open(f"/proc/{pid}/statm") as fh:
            resident_pages = int(fh.read().split()[1])
    except (OSError, IndexError, ValueError):
        return 0.0
    return resident_pages * os.sysconf("SC_PAGE_SIZE") / 2**20
