"""The dashboard on a real site (`fleet up`: router, gateway, registry, dashboard), in headless Chromium.

Debian's chromium (`apt-get install chromium`), driven by Playwright's Python package with
`executable_path`: `playwright install` (which downloads browsers) is never needed.
"""

import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bus import client, keys
from fleet.testing import LocalSite, dashboard_url, dashboard_view, free_port, synthetic_recording, tiny_policy_onnx

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
WAIT_MS = 15_000

sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (no `playwright install`)")
pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="apt-get install chromium")


def wait_for(what, timeout: float = 15.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            got = what()
            if got:
                return got
        except (OSError, ValueError):  # not up yet, or a file half written
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited {timeout} s for {what}")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Iterator[tuple[LocalSite, str]]:
    port = free_port()
    mp = pytest.MonkeyPatch()
    mp.setenv("FLEET_DASHBOARD_PORT", str(port))  # `fleet up` passes its environment to the dashboard
    s = LocalSite(tmp_path_factory.mktemp("dashboard") / "site")
    try:
        s.start()
        # Where it serves: the port asked for, unless something took it in between (then a free one).
        url = wait_for(lambda: dashboard_url(s.data))
        wait_for(lambda: {"gateway", "registry", "dashboard"}
                 <= {x["name"] for x in (dashboard_view(url) or {}).get("services", [])})
        yield s, url
    finally:
        s.stop()
        mp.undo()
    out = s.proc.stdout.read() if s.proc and s.proc.stdout else ""
    assert "dashboard died" not in out and "dashboard ignored SIGTERM" not in out, out  # a clean stop


def registry(site: LocalSite, command: str, body: dict, **kw):
    return client.call(site.admin(), keys.command("registry", command), body, retry_s=10, **kw)


def test_the_page_shows_a_robot_a_recording_and_a_policy_version_live(site, tmp_path):
    site, url = site
    alice = site.add_user("alice", "alice-password")  # the router reloads: the dashboard reconnects
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 1000})
        page.goto(url)
        expect = sync_api.expect
        expect(page.locator("#conn")).to_have_text("live", timeout=WAIT_MS)
        expect(page.locator('#services .chip[data-name="gateway"]')).to_be_visible(timeout=WAIT_MS)
        expect(page.locator('#workers tr[data-user="alice"] td.recordings')).to_have_text("0", timeout=WAIT_MS)
        page.evaluate("window.__loadedOnce = true")  # gone if the page ever reloads

        # A robot comes online: its liveliness token, as a robot's fleet link declares it.
        token = alice.liveliness().declare_token(keys.live("robot", "alice/r1"))
        robot = page.locator('#robots tr[data-id="alice/r1"]')
        expect(robot).to_be_visible(timeout=WAIT_MS)
        expect(page.locator("#n-robots")).to_have_text("1")

        # A request, claimed by that robot, then its recording uploaded: counted for its worker.
        rid = site.gateway("request.create", {"policy": "teleop", "task": "to the kitchen", "users": ["alice"],
                                              "episodes": 2})["request_id"]
        expect(page.locator(f'#requests tr[data-id="{rid}"] td.free')).to_have_text("2", timeout=WAIT_MS)
        claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
        expect(page.locator(f'#requests tr[data-id="{rid}"] td.claimed')).to_have_text("1", timeout=WAIT_MS)
        expect(robot.locator(f'td span[title="{rid}"]')).to_have_text(f"{rid[:8]}\u2026")
        rec = synthetic_recording("alice", claim["claim_id"], rid, steps=30, seed=1)
        assert client.upload(alice, "alice", claim["claim_id"], rec)["accepted"]
        alice_row = page.locator('#workers tr[data-user="alice"]')
        expect(alice_row.locator("td.recordings")).to_have_text("1", timeout=WAIT_MS)
        expect(alice_row.locator("td.total")).to_have_text("3.0 s")
        expect(page.locator(f'#requests tr[data-id="{rid}"] td.free')).to_have_text("1")
        expect(page.locator("#recent tbody tr")).to_have_count(1)

        # Policy versions with their figures, the live one marked, and the learning curve drawn.
        model, spec = tiny_policy_onnx()
        registry(site, "publish", {"kind": "control", "spec": spec, "promote": True, "episodes": 0,
                                   "figures": {"success_rate": 0.35, "spl": 0.2}}, bulk=model)
        v1 = page.locator('#versions tr[data-version="control-v1"]')
        expect(v1.locator(".badge.live")).to_be_visible(timeout=WAIT_MS)
        expect(v1.locator("td.figures")).to_have_text("success_rate 0.350, spl 0.200")
        registry(site, "publish", {"kind": "control", "spec": spec, "promote": True, "episodes": 1,
                                   "parent": "control-v1", "figures": {"success_rate": 0.6, "spl": 0.45}},
                 bulk=model)
        expect(page.locator('#versions tr[data-version="control-v2"] .badge.live')).to_be_visible(timeout=WAIT_MS)
        expect(v1.locator(".badge.live")).to_have_count(0)
        expect(page.locator("#n-live")).to_have_text("control-v2")
        expect(page.locator("#chart-policy polyline")).to_have_count(2)  # success_rate and spl
        expect(page.locator("#chart-policy circle")).to_have_count(4)

        # The robot goes offline.
        token.undeclare()
        expect(robot).to_have_count(0, timeout=WAIT_MS)
        assert page.evaluate("window.__loadedOnce") is True  # every change arrived live, no reload

        token = alice.liveliness().declare_token(keys.live("robot", "alice/r1"))  # back, for the screenshot
        expect(robot).to_be_visible(timeout=WAIT_MS)
        shot = tmp_path / "dashboard.png"
        page.screenshot(path=str(shot), full_page=True)
        assert shot.stat().st_size > 10_000
        print(f"screenshot: {shot}")
        token.undeclare()
        browser.close()


def test_a_dashboard_started_late_backfills_the_same_view_from_the_journals(site, tmp_path):
    site, url = site
    bob = site.add_user("bob", "bob-password")
    rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["bob"],
                                          "episodes": 3})["request_id"]
    for seed in range(2):
        claim = client.as_user(bob, "bob", "claim", {"request_id": rid, "robot": "b1"})
        client.upload(bob, "bob", claim["claim_id"], synthetic_recording("bob", claim["claim_id"], rid, seed=10 + seed))
    last = client.call(site.admin(), keys.journal("gateway"))["last_seq"]
    wait_for(lambda: (dashboard_view(url) or {}).get("seq", {}).get("gateway") == last)

    port = free_port()
    late = subprocess.Popen([sys.executable, "-m", "services.dashboard", "--data", str(site.data), "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url2 = f"http://127.0.0.1:{port}/"
        fresh = wait_for(lambda: (v := dashboard_view(url2) or {}).get("seq", {}).get("gateway") == last and v)
        old = dashboard_view(url)
        skip = ("services", "robots")  # presence has its own since times
        assert {k: v for k, v in fresh.items() if k not in skip} == {k: v for k, v in old.items() if k not in skip}
        assert {w["user"]: w["recordings"] for w in fresh["workers"]}["bob"] == 2
    finally:
        late.terminate()
        out = late.communicate(timeout=15)[0]
    assert late.returncode == 0, out
