from fleet import acl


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
