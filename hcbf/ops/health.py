"""Reading every service's loop health (``shared.health``) through the router."""

from __future__ import annotations

import logging

from shared.bus import Bus
from shared.health import Health, HealthError
from shared.wire import Keys

log = logging.getLogger("hcbf")


def query_health(bus: Bus, cell: str, timeout: float = 2.0) -> dict[str, Health]:
    """``{service: Health}`` of the services that answered ``hcbf/<cell>/health/*``.

    A reply that is not a valid record is logged (naming the key and the field) and left out.
    """
    keys = Keys(cell)
    out: dict[str, Health] = {}
    for key, payload in bus.query(keys.health_all, timeout=timeout).items():
        try:
            health = Health.from_json(payload)
        except HealthError as exc:
            log.warning("bad health reply on %s: %s", key, exc)
            continue
        if key != keys.health(health.service):
            log.warning("health reply on %s names service %r: ignored", key, health.service)
            continue
        out[health.service] = health
    return out
