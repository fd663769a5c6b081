"""The router reopens when Zenoh's runtime panics (fleet.router.PanicWatch): a panicked link task
leaves its client's declarations unrouted, and only stderr says so."""

import subprocess
import sys
import threading
import time

import zenoh

from bus.session import open_session
from bus.site import Site
from fleet import router
from fleet.testing import free_port, wait_until

PANIC = "thread 'rx-1' panicked at zenoh/src/net/routing/dispatcher/resource.rs:486:27:"


def test_a_rust_panic_on_stderr_is_noticed_and_still_shown() -> None:
    code = (
        "import os, sys, time\n"
        "from fleet.router import PanicWatch\n"
        "w = PanicWatch()\n"
        "print('before', file=sys.stderr, flush=True)\n"
        "assert not w.panicked.wait(0.3)\n"
        f"os.write(2, {PANIC!r}.encode() + b'\\ncalled `Option::unwrap()` on a `None` value\\n')\n"
        "print(w.panicked.wait(5))\n"
        "w.close()\n"
        "print('after', file=sys.stderr)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "True"
    assert done.stderr.splitlines() == ["before", PANIC, "called `Option::unwrap()` on a `None` value", "after"]


def test_the_router_reopens_after_a_panic_and_its_clients_carry_on(tmp_path, caplog) -> None:
    site = Site(tmp_path / "site")
    site.init(free_port())
    stop, panicked = threading.Event(), threading.Event()
    serving = threading.Thread(target=router.run, args=(site, stop), kwargs={"panicked": panicked, "poll_s": 0.05})
    caplog.set_level("INFO", logger="router")
    serving.start()
    a = b = None
    try:
        a, b = (open_session(site.bus(name), persistent=True) for name in ("gateway", "registry"))
        got: list[bytes] = []
        key = "fleet/test/panic"
        b.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))

        def delivered() -> bool:
            got.clear()
            a.put(key, b"x", congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(0.1)
            return bool(got)

        wait_until(delivered, 10, "a put through the router")
        panicked.set()
        wait_until(lambda: "reopening the router" in caplog.text, 10, "the router to reopen")
        assert not panicked.is_set()
        wait_until(delivered, 20, "a put through the reopened router, the clients reconnected")
    finally:
        for s in (a, b):
            if s is not None:
                s.close()
        stop.set()
        serving.join(10)
