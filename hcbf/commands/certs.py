"""``hcbf certs``: a cell's CA and one certificate per identity (mutual TLS on the bus).

::

    hcbf certs init DIR [--cell C] [--host NAME_OR_IP ...] [--days 365] [--force]
    hcbf certs show DIR                 # every certificate with its expiry (exit 1 if one expired)
    hcbf certs rotate DIR IDENTITY      # new key + certificate for one identity, same CA
    hcbf certs revoke DIR IDENTITY      # delete it and list it in DIR/revoked.txt (router: no ACL subject)
    hcbf certs acl [--cell C] [--bridge-backend B] [--markdown]   # the generated router ACL
"""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("certs", help="create and inspect the cell's certificates (mTLS identities)")
    csub = p.add_subparsers(dest="certs_command", metavar="ACTION")
    csub.required = True

    i = csub.add_parser("init", help="create a CA and one certificate + key per identity")
    i.add_argument("dir", help="certificate directory to create")
    i.add_argument("--cell", default="cell0", help="cell the certificates are for")
    i.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                   help="extra subject alternative name of the router certificate (repeatable)")
    i.add_argument("--days", type=int, default=365, help="validity of the certificates (default: 365)")
    i.add_argument("--force", action="store_true", help="replace an existing CA and every certificate")
    i.set_defaults(func=_init)

    s = csub.add_parser("show", help="list the certificates of DIR with their expiry")
    s.add_argument("dir", help="certificate directory")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.set_defaults(func=_show)

    r = csub.add_parser("rotate", help="issue a new key and certificate for one identity (same CA)")
    r.add_argument("dir", help="certificate directory")
    r.add_argument("identity", help="identity to re-issue (perception, controller, safety, ...)")
    r.add_argument("--cell", default="cell0", help="cell the certificate is for")
    r.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                   help="extra subject alternative name (repeatable; used for the router identity only)")
    r.add_argument("--days", type=int, default=365, help="validity of the certificate")
    r.set_defaults(func=_rotate)

    v = csub.add_parser("revoke", help="remove an identity: the router (restarted) grants it nothing")
    v.add_argument("dir", help="certificate directory")
    v.add_argument("identity", help="identity to revoke")
    v.set_defaults(func=_revoke)

    a = csub.add_parser("acl", help="print the router's access control for a cell")
    a.add_argument("--cell", default="cell0", help="cell whose key expressions the rules name")
    a.add_argument("--bridge-backend", default="sim",
                   help="the cell's robot bridge backend: sim | franky | pylibfranka (replay may command only sim)")
    a.add_argument("--markdown", action="store_true", help="the table of docs/wire.md")
    a.set_defaults(func=_acl)


def _init(args: argparse.Namespace) -> int:
    from shared.security.certs import CertError, init_certs

    try:
        files = init_certs(args.dir, cell=args.cell, hosts=args.host, days=args.days, force=args.force)
    except (CertError, ValueError, OSError) as exc:
        print(f"hcbf certs init: {exc}", file=sys.stderr)
        return 1
    print(f"hcbf certs init: CA and {len(files) - 1} identities for cell {args.cell} in {args.dir} "
          f"(valid {args.days} days; keys mode 0600)")
    return 0


def _show(args: argparse.Namespace) -> int:
    from shared.security.certs import SOON_DAYS, CertError, list_certs

    try:
        certs = list_certs(args.dir)
    except CertError as exc:
        print(f"hcbf certs show: {exc}", file=sys.stderr)
        return 1
    if not certs:
        print(f"hcbf certs show: no certificates in {args.dir}", file=sys.stderr)
        return 1
    expired = False
    rows = []
    for c in certs:
        left = c.days_left()
        state = "EXPIRED" if left < 0 else ("expires soon" if left < SOON_DAYS else "ok")
        expired |= left < 0
        rows.append({"file": c.path.name, "common_name": c.common_name, "not_after": c.not_after.isoformat(),
                     "days_left": round(left, 2), "state": state, "ca": c.is_ca, "sans": list(c.sans)})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            sans = f"  SAN {', '.join(r['sans'])}" if r["sans"] and r["common_name"] == "router" else ""
            print(f"{r['file']:<18} {r['common_name']:<16} until {r['not_after'][:16]}  "
                  f"{r['days_left']:8.1f} days  {r['state']}{sans}")
    return 1 if expired else 0


def _rotate(args: argparse.Namespace) -> int:
    from shared.security.certs import CertError, issue
    from shared.security.identities import check_identity_name

    try:
        check_identity_name(args.identity)
        path = issue(args.dir, args.identity, cell=args.cell, hosts=args.host, days=args.days)
    except (CertError, ValueError, OSError) as exc:
        print(f"hcbf certs rotate: {exc}", file=sys.stderr)
        return 1
    print(f"hcbf certs rotate: new key and certificate {path}; restart {args.identity} to use it")
    return 0


def _revoke(args: argparse.Namespace) -> int:
    from shared.security.certs import revoke

    try:
        revoke(args.dir, args.identity)
    except (ValueError, OSError) as exc:
        print(f"hcbf certs revoke: {exc}", file=sys.stderr)
        return 1
    print(f"hcbf certs revoke: {args.identity} removed and listed in {args.dir}/revoked.txt; "
          "restart the router to apply it")
    return 0


def _acl(args: argparse.Namespace) -> int:
    from shared.security.acl import access_control, markdown_table

    if args.markdown:
        print(markdown_table(bridge_backend=args.bridge_backend))
    else:
        print(json.dumps(access_control(args.cell, args.bridge_backend), indent=2))
    return 0
