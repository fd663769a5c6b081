from bus import acl


def test_each_user_reaches_only_their_keys_and_reads_public_ones():
    cfg = acl.access_control("fleet", ["gateway", "admin"], ["alice", "bob"])
    assert cfg["default_permission"] == "deny"
    rules = {r["id"]: r for r in cfg["rules"]}
    policies = {p["subjects"][0]: p["rules"] for p in cfg["policies"]}
    assert rules["own-alice"]["key_exprs"][0] == "fleet/user/alice/**"
    assert "own-bob" not in policies["user-alice"]
    assert set(policies["user-alice"]) == {"own-alice", "public-ask", "public-get"}
    assert "put" not in rules["public-ask"]["messages"] and rules["public-get"]["flows"] == ["egress"]
    assert rules["services"]["key_exprs"] == ["fleet/**"]


def test_dictionary_lines():
    text = acl.dictionary({"gateway": "g"}, {"alice": "a", "gateway": "evil"})
    assert text.splitlines() == ["alice:a", "gateway:g"]


def test_every_session_waits_60_s_before_closing_a_blocked_link():
    """Zenoh's 5 s closed a slow uplink's link under every large upload (bench/slow_link.py)."""
    import json

    import zenoh

    from bus.session import WAIT_BEFORE_CLOSE_US, BusConfig, TlsConfig

    def wait(cfg: dict) -> int:
        zenoh.Config.from_json5(json.dumps(cfg))  # Zenoh takes the key
        return cfg["transport"]["link"]["tx"]["queue"]["congestion_control"]["block"]["wait_before_close"]

    router = acl.router_config("tcp/127.0.0.1:7447", "/d", "k", acl.access_control("fleet", ["gateway"], ["alice"]))
    tls = TlsConfig(root_ca="/ca.pem")
    assert WAIT_BEFORE_CLOSE_US == 60_000_000
    assert wait(router) == wait(BusConfig().zenoh_config()) == WAIT_BEFORE_CLOSE_US
    assert wait(BusConfig(user="alice", password="k", tls=tls).zenoh_config(persistent=True)) == WAIT_BEFORE_CLOSE_US
