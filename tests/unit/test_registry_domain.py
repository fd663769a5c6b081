import pytest

from bus.domain import Answer, Command, Folded, fold
from bus.envelope import Event
from bus.errors import FleetError
from services.registry.domain import DOMAIN

R = DOMAIN
SPEC = {"inputs": {"obs": {}}, "outputs": {"wheels": {}}}


def run(f: Folded, name: str, body: dict, n=[0]):  # noqa: B006 - a counter for command ids
    n[0] += 1
    spec = R.service_commands[name]
    # publish as the shell's prepare step leaves it: the model stored, its sha and size in the body
    typed = spec.body(model=b"", **body) if name == "publish" else spec.body.parse(body, name)
    d = R.decide(f.state, Command(name, f"c{n[0]}", typed, None, n[0]))
    if isinstance(d, Answer):
        return d.result
    for draft in d:
        fold(R, [Event("registry", f.seq + 1, draft.type, n[0], "registry", f"c{n[0]}", draft.body)], f)
    return f.answers[f"c{n[0]}"]


def publish(f, kind="control", promote=False, parent=""):
    return run(f, "publish", {"kind": kind, "sha": "a" * 64, "size": 10, "spec": SPEC, "parent": parent,
                              "episodes": 0, "steps": 100, "figures": {"success_rate": 0.9}, "note": "",
                              "promote": promote})


def test_versions_live_promote_rollback():
    f = Folded(R.initial())
    v1 = publish(f, promote=True)
    assert v1["version"] == "control-v1" and v1["live"]
    v2 = publish(f, parent="control-v1")
    assert v2["version"] == "control-v2" and not v2["live"] and v2["parent"] == "control-v1"
    assert publish(f, kind="perception")["version"] == "perception-v1"
    assert run(f, "promote", {"version": "control-v2"})["live"]
    assert f.state.live == {"control": "control-v2"}
    assert run(f, "rollback", {"kind": "control"})["version"] == "control-v1"
    assert f.state.live["control"] == "control-v1"
    with pytest.raises(FleetError) as e:
        run(f, "rollback", {"kind": "control"})
    assert e.value.code == "nothing_to_roll_back"
    assert [v["version"] for v in run(f, "list", {"kind": "control"})] == ["control-v1", "control-v2"]


def test_unknown_parent_and_version():
    f = Folded(R.initial())
    with pytest.raises(FleetError):
        publish(f, parent="control-v9")
    with pytest.raises(FleetError) as e:
        run(f, "promote", {"version": "control-v9"})
    assert e.value.code == "not_found"
