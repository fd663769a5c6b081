"""The router's configuration: its user/password dictionary and ACL, generated from the users.

Services (and the admin) reach all of `<prefix>/**`; user `u` reaches only `<prefix>/user/u/**`
(everything, both ways), may read the public policy keys `<prefix>/policy/**`, and may hold
liveliness tokens for their own robots under `<prefix>/live/robot/u/**`.
"""

from __future__ import annotations

from typing import Any

from bus.session import tx_config

ALL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
]
BOTH = ["ingress", "egress"]


def dictionary(service_keys: dict[str, str], user_keys: dict[str, str]) -> str:
    """The usrpwd dictionary file: one `user:password` line each (services win a name clash)."""
    merged = {**user_keys, **service_keys}
    return "".join(f"{u}:{k}\n" for u, k in sorted(merged.items()))


def access_control(prefix: str, services: list[str], users: list[str],
                   router_cns: list[str] | None = None) -> dict[str, Any]:
    rules: list[dict[str, Any]] = [
        {"id": "services", "messages": ALL_MESSAGES, "flows": BOTH, "permission": "allow",
         "key_exprs": [f"{prefix}/**"]},
        # Users ask for public keys (ingress) and receive their samples and replies (egress); no writes.
        {"id": "public-ask", "messages": ["declare_subscriber", "query"], "flows": ["ingress"],
         "permission": "allow", "key_exprs": [f"{prefix}/policy/**"]},
        {"id": "public-get", "messages": ["put", "delete", "reply"], "flows": ["egress"],
         "permission": "allow", "key_exprs": [f"{prefix}/policy/**"]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "services", "usernames": sorted(services)}]
    policies: list[dict[str, Any]] = [{"rules": ["services"], "subjects": ["services"]}]
    if router_cns:
        # The other routers of the site, by the common name of their certificate: a router that dials
        # another learns no user name for it (user/password is checked by the side that accepts only).
        subjects.append({"id": "routers", "cert_common_names": sorted(router_cns)})
        policies.append({"rules": ["services"], "subjects": ["routers"]})
    for u in sorted(users):
        rules.append({"id": f"own-{u}", "messages": ALL_MESSAGES, "flows": BOTH, "permission": "allow",
                      "key_exprs": [f"{prefix}/user/{u}/**", f"{prefix}/live/robot/{u}",
                                    f"{prefix}/live/robot/{u}/**"]})
        subjects.append({"id": f"user-{u}", "usernames": [u]})
        policies.append({"rules": [f"own-{u}", "public-ask", "public-get"], "subjects": [f"user-{u}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config(endpoint: str, dictionary_file: str, router_key: str, acl: dict[str, Any],
                  tls: dict[str, Any] | None = None) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": "router", "password": router_key,
                                          "dictionary_file": dictionary_file}},
                      "link": {"tx": tx_config()}},
        "access_control": acl,
        "adminspace": {"enabled": False},
    }
    if tls:
        cfg["transport"]["link"]["tls"] = tls
    return cfg
