"""`fleet certs init|router|robot|service|list`: the site CA and the certificates it signs (see bus/certs.py)."""

from __future__ import annotations

import argparse
import json

from bus.certs import CA_DAYS, LEAF_DAYS, CertStore
from fleet.commands.common import add_data_arg, add_json_arg, emit, table


def _days(text: str) -> int:
    """A validity in whole days, at least 1 (0 made a certificate already expired)."""
    try:
        days = int(text)
    except ValueError:
        days = 0
    if days < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number of days, at least 1")
    return days


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("certs", help="the site's CA, and certificates for the router, services and robots")
    s = p.add_subparsers(dest="action", required=True)

    init = s.add_parser("init", help="make the site CA (an EC P-256 key and a self-signed certificate)")
    _common(init)
    init.add_argument("--days", type=_days, default=CA_DAYS, help="validity (default %(default)s)")
    init.add_argument("--cn", default="OpenBot-Fleet site CA", help="the CA's common name")
    init.add_argument("--force", action="store_true", help="replace an existing CA (invalidates what it signed)")
    init.set_defaults(func=_init)

    router = s.add_parser("router", help="the router's certificate, for the addresses and names clients dial")
    _common(router, leaf=True)
    router.add_argument("--host", action="append", default=[], help="an IP address of the router (repeatable)")
    router.add_argument("--dns", action="append", default=[], help="a host name of the router (repeatable)")
    router.add_argument("--name", default="router",
                        help="another router of the site (`fleet service router --name NAME`): its own key")
    router.set_defaults(func=lambda a: _issue(a, "router", a.name, hosts=a.host, dns=a.dns))

    for kind, what in (("robot", "a robot's client certificate (CN=NAME), for mutual TLS"),
                       ("service", "a service's client certificate, for a service on another machine")):
        leaf = s.add_parser(kind, help=what)
        _common(leaf, leaf=True)
        leaf.add_argument("name", help=f"the {kind}'s name: the certificate's CN")
        leaf.set_defaults(func=lambda a, kind=kind: _issue(a, kind, a.name))

    lst = s.add_parser("list", help="the certificates, their expiry and whether the site CA signed them")
    _common(lst)
    lst.set_defaults(func=_list)


def _common(p: argparse.ArgumentParser, leaf: bool = False) -> None:
    add_data_arg(p)
    add_json_arg(p)
    if leaf:
        p.add_argument("--days", type=_days, default=LEAF_DAYS,
                       help="validity (default %(default)s, capped at the CA's own)")
        p.add_argument("--force", action="store_true", help="issue a new certificate over an existing one")


def _init(args: argparse.Namespace) -> int:
    path = CertStore(args.data.resolve()).init_ca(args.cn, days=args.days, force=args.force)
    emit(args, {"ca": str(path)}, f"made the site CA: {path} (its key beside it, mode 0600)")
    return 0


def _issue(args: argparse.Namespace, kind: str, name: str, **kw: list[str]) -> int:
    store = CertStore(args.data.resolve())
    path = store.issue(kind, name, days=args.days, force=args.force, **kw)
    info = store.info(path, kind)
    text = f"issued {kind} {name}: {path} (until {info.not_after:%Y-%m-%d}"
    text += f"; {', '.join(info.sans)})" if info.sans else ")"
    if kind == "robot":
        tls = store.client_tls(kind, name)
        text += ("\nthe robot's bus config takes (copy the three files to the robot):\n"
                 + json.dumps({"tls": {"root_ca": tls.root_ca, "cert": tls.cert, "key": tls.key}}, indent=2))
    emit(args, info.to_dict(), text)
    return 0


def _list(args: argparse.Namespace) -> int:
    infos = CertStore(args.data.resolve()).list()
    rows = [{**i.to_dict(), "not_after": f"{i.not_after:%Y-%m-%d}"} for i in infos]
    emit(args, [i.to_dict() for i in infos],
         table(rows, ["kind", "name", "not_after", "days_left", "signed_by_ca", "sans"]))
    return 0
