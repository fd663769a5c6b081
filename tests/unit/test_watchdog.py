"""The watchdog's rule (bus.watchdog) and the supervisor's side of it (fleet.launcher): a process
that exits DEAF_EXIT is started again even without --restart; any other exit code is not."""

import sys

from bus.site import Site
from bus.watchdog import DEAF_EXIT, MISSES, Probes, stalled
from fleet.launcher import ProcessSpec, Supervisor
from fleet.testing import wait_until


def test_silent_probes_in_a_row_make_a_session_deaf_and_anything_else_starts_the_count_again() -> None:
    p = Probes()
    for _ in range(MISSES - 1):
        p = p.after("silent")
    assert not p.deaf()
    assert p.after("silent").deaf()
    assert not p.after("answered").after("silent").deaf()
    # Without a router the session is reconnecting by itself: that is not deafness.
    assert p.after("offline").misses == 0
    # A probe behind the process's own bulk data says nothing either way.
    assert p.after("busy") == p and p.after("busy").after("silent").deaf()


def test_a_worker_is_stalled_only_past_its_limit_and_only_when_watched() -> None:
    assert not stalled(100.0, 159.0, 60.0)
    assert stalled(100.0, 161.0, 60.0)
    assert not stalled(0.0, 1e9, None)


def spec(name: str, code: int) -> ProcessSpec:
    return ProcessSpec(name, [sys.executable, "-c", f"import sys; sys.exit({code})"])


def test_the_supervisor_restarts_a_process_that_asks_and_reports_one_that_fails(tmp_path) -> None:
    site = Site(tmp_path / "site")
    said: list[str] = []
    sup = Supervisor(site, [], say=said.append)
    (site.data / "logs").mkdir(parents=True)
    sup.launch(spec("deaf", DEAF_EXIT))
    sup.launch(spec("broken", 1))
    wait_until(lambda: all(r.proc.poll() is not None for r in sup.running.values()), 30, "both to exit")
    assert sup.check() == ["broken"]  # the one that stays down
    assert sup.failed == ["broken"]
    assert sup.running["deaf"].restarts == 1
    assert any("restarting deaf" in s for s in said)
    sup.stop_all()


def test_a_closed_or_unconnected_session_is_offline_not_deaf() -> None:
    import json

    import zenoh

    from bus.watchdog import Watchdog

    s = zenoh.open(zenoh.Config.from_json5(json.dumps({"mode": "peer", "scouting": {"multicast": {"enabled": False}}})))
    try:
        assert Watchdog(s, "fleet/probe/t", print).probe() == "offline"  # no router at all
    finally:
        s.close()
    assert Watchdog(s, "fleet/probe/t", print).probe() == "offline"
