"""Runs one service process: logging, signals, the bus session, the worker loop, a clean close."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

import zenoh

from bus import keys
from bus.errors import FleetError
from bus.service import ServiceShell
from bus.session import close_session, open_session
from bus.site import Site, default_data_dir
from bus.watchdog import DEAF_EXIT, Watchdog


def setup_logging(name: str) -> None:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")


def exit_process(code: int) -> NoReturn:
    """End the process with `code` once its work is closed and flushed, skipping the interpreter's
    teardown: there the native libraries' threads (Zenoh's, ONNX Runtime's, the renderer's) at times
    aborted a process that had finished cleanly ("terminate called without an active exception",
    SIGABRT), under load."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def exit_for_restart(why: str) -> NoReturn:
    """The watchdog's verdict (bus.watchdog): log it and exit DEAF_EXIT, which `fleet up` restarts."""
    logging.getLogger(__name__).error("%s; exiting with code %d so that the supervisor starts this process "
                                      "afresh", why, DEAF_EXIT)
    exit_process(DEAF_EXIT)


def service_main(name: str, build: Callable[[Site, zenoh.Session, argparse.Namespace], ServiceShell],
                 add_args: Callable[[argparse.ArgumentParser], None] | None = None,
                 argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=f"fleet service {name}")
    parser.add_argument("--data", type=Path, default=default_data_dir(), help="the site's data folder")
    if add_args:
        add_args(parser)
    args = parser.parse_args(argv)
    setup_logging(name)
    site = Site(args.data.resolve())
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = open_session(site.bus(name), persistent=True, stop=stop)
    except FleetError as e:
        if stop.is_set():
            return 0
        # why it could not start, with what to do (no site in --data, refused credentials), in its log
        # and on `fleet service NAME`'s stderr; 2 as for the command line's other user errors
        logging.getLogger(name).error("%s", e)
        return 2
    shell = build(site, session, args)
    shell.stop = stop
    shell.start()
    logging.getLogger(name).info("%s up: %d events replayed, serving", name, shell.folded.seq)
    watchdog = Watchdog(session, keys.probe(name), exit_for_restart).start()
    try:
        shell.run()
    finally:
        watchdog.close()
        shell.close()
        close_session(session)
    return 0
