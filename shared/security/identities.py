"""The identities of a cell: who a session is, proven by its certificate's common name.

One certificate per identity (``hcbf certs init``); the router's ACL (``shared.security.acl``)
grants each identity its puts, subscriptions, queries and liveliness tokens. Zenoh's
``source_info`` and a message's ``source`` field are written by the sender and prove nothing.
"""

from __future__ import annotations

__all__ = ["IDENTITIES", "ROUTER", "SERVICE_IDENTITY", "check_identity_name"]

ROUTER = "router"

#: Every identity a cell's CA issues a certificate for (docs/deploy.md, "Security").
IDENTITIES: tuple[str, ...] = (
    "perception",
    "controller",
    "safety",
    "robot_bridge",
    "monitor",     # also `hcbf up`'s own summary session and `hcbf health`
    "recorder",
    "replay",
    "operator",    # `hcbf robot recover`, and tools that publish for tests (chaos, benches)
    ROUTER,
)

#: The identity each service process uses by default.
SERVICE_IDENTITY: dict[str, str] = {
    "perception": "perception",
    "controller": "controller",
    "safety": "safety",
    "robot_bridge": "robot_bridge",
    "monitor": "monitor",
}


def check_identity_name(name: str) -> str:
    if name not in IDENTITIES:
        raise ValueError(f"unknown identity {name!r}; choose one of {', '.join(IDENTITIES)}")
    return name
