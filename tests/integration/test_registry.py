"""The registry on a real site: publish, promote, robots hear of it in real time and fetch it by hash."""

import time

import numpy as np
import onnxruntime as ort
import pytest

from bus import client, keys, policies
from bus.errors import FleetError
from fleet.testing import LocalSite, tiny_policy_onnx


def registry(site: LocalSite, command: str, body: dict | None = None, **kw):
    return client.call(site.admin(), keys.command("registry", command), body, retry_s=10, **kw)


def test_publish_promote_notify_fetch_rollback(site: LocalSite):
    robot = site.add_user("alice", "alice-password")
    heard: list[dict] = []
    sub = policies.watch_live(robot, "control", heard.append)
    time.sleep(0.5)
    m1, spec = tiny_policy_onnx(scale=0.5)
    v1 = registry(site, "publish", {"kind": "control", "spec": spec, "promote": True, "figures": {"spl": 0.5}},
                  bulk=m1)
    m2, _ = tiny_policy_onnx(scale=2.0)
    v2 = registry(site, "publish", {"kind": "control", "spec": spec, "parent": v1["version"]}, bulk=m2)
    assert (v1["version"], v1["live"], v2["live"]) == ("control-v1", True, False)
    registry(site, "promote", {"version": v2["version"]})
    deadline = time.monotonic() + 5
    while len(heard) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [h["version"] for h in heard] == ["control-v1", "control-v2"]

    live = policies.live(robot, "control")
    assert live["version"] == "control-v2" and live["sha"] == v2["sha"]
    model = policies.fetch_model(robot, live["sha"])
    run = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    out = run.run(["wheels"], {"obs": np.ones((1, 4), np.float32)})[0]
    assert out == pytest.approx(np.tanh([[2.0, 2.0]]), rel=1e-5)

    registry(site, "rollback", {"kind": "control"})
    deadline = time.monotonic() + 5
    while len(heard) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert heard[-1]["version"] == "control-v1" and policies.live(robot, "control")["version"] == "control-v1"
    sub.undeclare()


def test_bad_models_and_users_cannot_publish(site: LocalSite):
    robot = site.add_user("alice", "alice-password")
    model, spec = tiny_policy_onnx()
    with pytest.raises(FleetError) as e:
        registry(site, "publish", {"kind": "control", "spec": spec}, bulk=b"not onnx at all")
    assert e.value.code == "invalid" and "model" in e.value.fields
    with pytest.raises(FleetError) as e:
        registry(site, "publish", {"kind": "control", "spec": {"inputs": {"x": {}}, "outputs": {"wheels": {}}}},
                 bulk=model)
    assert e.value.code == "invalid" and "spec" in e.value.fields
    with pytest.raises(FleetError) as e:  # the router drops a worker's command to a service
        client.call(robot, keys.command("registry", "publish"), {"kind": "control", "spec": spec}, bulk=model,
                    timeout=2)
    assert e.value.code == "unavailable"
    with pytest.raises(FleetError) as e:
        policies.live(robot, "control")
    assert e.value.code == "not_found"
    assert registry(site, "list") == []
