"""A dashboard whose bus session stops being heard ends itself and `fleet up` starts it again
(bus.watchdog). Deafness is made real through the router: a test client serves the dashboard's
probe key and never answers, so the probes time out as they do on a link whose task has died."""

import time

import zenoh

from bus import keys
from bus.watchdog import DEAF_EXIT, MISSES, PERIOD_S, TIMEOUT_S
from fleet.testing import LocalSite, dashboard_url, dashboard_view, wait_until


def test_a_deaf_dashboard_exits_to_be_restarted_and_comes_back_current(tmp_path) -> None:
    with LocalSite(tmp_path / "site") as site:
        first = site.pids()["dashboard"]
        held: list[zenoh.Query] = []  # kept unanswered until they time out
        silent = site.admin().declare_queryable(keys.probe("dashboard"), held.append)
        deaf_after = MISSES * (PERIOD_S + TIMEOUT_S)
        wait_until(lambda: site.pids()["dashboard"] != first, deaf_after + 30, "the dashboard restarted")
        silent.undeclare()
        log = (site.data / "logs" / "dashboard.log").read_text()
        assert "the bus session is deaf" in log and f"exiting with code {DEAF_EXIT}" in log
        # The site went on (a fleet up that had stopped would have no gateway), and the new dashboard
        # hears what happens next.
        site.add_user("alice", "alice-password")

        def current() -> bool:
            view = dashboard_view(dashboard_url(site.data))  # None until the new process serves
            return view is not None and view["seq"]["gateway"] >= 1

        wait_until(current, 30, "the restarted dashboard to see the new user")
        second = site.pids()["dashboard"]
        time.sleep(MISSES * PERIOD_S + 1)  # its probes are answered now: it stays
        assert site.pids()["dashboard"] == second
