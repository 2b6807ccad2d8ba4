"""The router's access control, generated per cell from ONE table (``grants``).

Default deny. Each identity (certificate common name) gets exactly the capabilities below;
``access_control(cell, bridge_backend)`` turns them into Zenoh's ``access_control`` section
(rules x subjects x policies), ``markdown_table`` into the table of docs/wire.md.

A capability maps to Zenoh ACL messages on both flows of the router, because the router
checks a message when it enters (ingress, from the sender) and when it leaves (egress, to the
receiver)::

    put        ingress put                         + egress declare_subscriber on hcbf/<cell>/**
    subscribe  ingress declare_subscriber          + egress put
    query      ingress query                       + egress reply
    token      ingress liveliness_token
    serve      ingress declare_queryable, reply    + egress query on hcbf/<cell>/**
    watch      ingress declare_liveliness_subscriber, liveliness_query
               + egress liveliness_token, reply

so a perception client's put on ``qdot_safe`` is dropped at the router's ingress, and a
subscriber never sees it. The admin space (``@/**``) is only queryable by ``operator``.

Replay: it re-sends a recording, so on a cell whose robot bridge backend is not ``sim`` it
may put nothing that feeds the control path (``qdot_safe``, ``qdot_perf``, ``body_parts``,
``robot_state``): a replayed command or person would reach a real arm. Anything but ``sim``
is treated as real.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from shared.security.identities import IDENTITIES, ROUTER
from shared.wire.keys import Keys

__all__ = ["ADMIN_SPACE", "CAPABILITIES", "Grant", "access_control", "grants", "markdown_table"]

ADMIN_SPACE = "@/**"

CAPABILITIES: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    "put": (("ingress", ("put",)), ("egress", ("declare_subscriber",))),
    "subscribe": (("ingress", ("declare_subscriber",)), ("egress", ("put",))),
    "query": (("ingress", ("query",)), ("egress", ("reply",))),
    "token": (("ingress", ("liveliness_token",)),),
    "serve": (("ingress", ("declare_queryable", "reply")), ("egress", ("query",))),
    "watch": (
        ("ingress", ("declare_liveliness_subscriber", "liveliness_query")),
        ("egress", ("liveliness_token", "reply")),
    ),
}


@dataclass
class Grant:
    """What one identity may do in one cell: key expressions per capability."""

    identity: str
    put: list[str] = field(default_factory=list)
    subscribe: list[str] = field(default_factory=list)
    query: list[str] = field(default_factory=list)
    token: list[str] = field(default_factory=list)
    serve: list[str] = field(default_factory=list)
    watch: list[str] = field(default_factory=list)

    def of(self, capability: str) -> list[str]:
        return getattr(self, capability)


def is_sim(bridge_backend: str) -> bool:
    return bridge_backend == "sim"


def grants(cell: str, bridge_backend: str = "sim") -> dict[str, Grant]:
    """THE table: every identity's capabilities in ``cell``."""
    k = Keys(cell)
    alive = k.liveliness_all

    def tok(service: str) -> list[str]:  # its name token + its per-session instance tokens
        return [k.liveliness(service), k.instances(service)]
    control_path = [k.qdot_safe, k.qdot_perf, k.body_parts, k.robot_state]
    replay_puts = [k.perception_status, k.safety_status]
    if is_sim(bridge_backend):
        replay_puts = control_path + replay_puts
    table = [
        Grant("perception", put=[k.body_parts, k.perception_status], subscribe=[k.robot_state],
              token=tok("perception"), serve=[k.health("perception")],
              watch=[k.liveliness("perception")]),  # its own token: `hcbf health` as itself
        Grant("controller", put=[k.qdot_perf], subscribe=[k.robot_state],
              token=tok("controller"), serve=[k.health("controller")],
              watch=[k.liveliness("controller")]),
        Grant("safety", put=[k.qdot_safe, k.safety_status],
              subscribe=[k.body_parts, k.qdot_perf, k.robot_state],
              token=tok("safety"), serve=[k.health("safety")], watch=[alive, k.instances_all]),
        Grant("robot_bridge", put=[k.robot_state], subscribe=[k.qdot_safe, k.robot_recover],
              token=tok("robot_bridge"), serve=[k.health("robot_bridge")],
              watch=[alive, k.instances_all]),
        Grant("monitor", subscribe=[k.all], query=[k.all], token=tok("monitor"), serve=[k.health("monitor")],
              watch=[alive, k.instances_all]),
        Grant("recorder", subscribe=[k.all], query=[k.all], watch=[alive, k.instances_all]),
        Grant("replay", put=replay_puts, watch=[alive]),
        Grant("operator", put=[k.robot_recover], subscribe=[k.all], query=[k.all, ADMIN_SPACE],
              watch=[alive, k.instances_all]),
        # Router-to-router links (one router per host) carry everything of the cell.
        Grant(ROUTER, put=[k.all], subscribe=[k.all], query=[k.all], token=[alive, k.instances_all], serve=[k.all],
              watch=[alive, k.instances_all]),
    ]
    out = {g.identity: g for g in table}
    missing = set(IDENTITIES) - set(out)
    if missing:  # a new identity must get its rule here (secure by default)
        raise AssertionError(f"identities without an ACL grant: {sorted(missing)}")
    return out


def access_control(cell: str, bridge_backend: str = "sim", revoked: Iterable[str] = ()) -> dict:
    """Zenoh's ``access_control`` config section for ``cell`` (default deny).

    ``revoked`` identities (``hcbf certs revoke``) get no subject at all: denied everything.
    """
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    gone = set(revoked)
    for identity, grant in grants(cell, bridge_backend).items():
        if identity in gone:
            continue
        # The subject id is the identity: Zenoh's denial log lines name it ("<zid> on <id>").
        subjects.append({"id": identity, "cert_common_names": [identity]})
        rule_ids = []
        for capability, flows in CAPABILITIES.items():
            key_exprs = grant.of(capability)
            if not key_exprs:
                continue
            for flow, messages in flows:
                rid = f"{identity}.{capability}.{flow}"
                exprs = list(key_exprs)
                if capability in ("put", "serve") and flow == "egress":
                    # A publisher must learn of wildcard subscribers too (a recorder's
                    # hcbf/<cell>/**): Zenoh checks that the declared expression is inside the
                    # rule's, and a client sends nothing for which it knows no subscriber.
                    # Likewise a queryable must receive wildcard queries (health/*); it only
                    # ever answers on its own key (ingress reply rule).
                    exprs = [Keys(cell).all]
                rules.append({
                    "id": rid,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": list(messages),
                    "key_exprs": exprs,
                })
                rule_ids.append(rid)
        policies.append({"id": identity, "rules": rule_ids, "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _cell_relative(key: str, cell: str) -> str:
    root = Keys(cell).root + "/"
    return "`" + (key[len(root):] if key.startswith(root) else key) + "`"


def markdown_table(cell: str = "<cell>", bridge_backend: str = "sim") -> str:
    """The ACL as a markdown table (keys relative to ``hcbf/<cell>/``), for docs/wire.md."""
    name = "CELL" if cell == "<cell>" else cell
    rows = ["| identity | put | subscribe | query | liveliness token | serves (queryable) | liveliness watch |",
            "|---|---|---|---|---|---|---|"]

    def cells(keys: Iterable[str]) -> str:
        return ", ".join(_cell_relative(x, name) for x in keys) or "-"

    for identity, g in grants(name, bridge_backend).items():
        rows.append(f"| `{identity}` | {cells(g.put)} | {cells(g.subscribe)} | {cells(g.query)} "
                    f"| {cells(g.token)} | {cells(g.serve)} | {cells(g.watch)} |")
    return "\n".join(rows)
