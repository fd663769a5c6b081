"""The dashboard's web side: one static page, a JSON snapshot and Server-Sent Events, in the stdlib.

    GET /             the page (static/index.html, app.js, style.css; no CDN, no build step)
    GET /api/view     the latest view snapshot, JSON
    GET /api/events   SSE: an `view` event with the whole snapshot each time it changes

The HTTP threads never touch Zenoh or the view: the bus worker hands them finished JSON through
the Hub, and each SSE stream waits on the Hub's condition for a newer version.
"""

from __future__ import annotations

import errno
import logging
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

log = logging.getLogger("dashboard.web")

STATIC = Path(__file__).with_name("static")
HTML = ("index.html", "text/html; charset=utf-8")
FILES = {"/": HTML, "/index.html": HTML, "/app.js": ("app.js", "text/javascript; charset=utf-8"),
         "/style.css": ("style.css", "text/css; charset=utf-8")}
KEEPALIVE_S = 15.0  # an SSE comment this often, so proxies and the browser keep the stream open


class Hub:
    """The latest snapshot (JSON bytes) with a version number; SSE streams wait for newer ones."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._version = 0
        self._data = b"{}"
        self.closed = False

    def publish(self, data: bytes) -> None:
        with self._cv:
            self._version += 1
            self._data = data
            self._cv.notify_all()

    def latest(self) -> tuple[int, bytes]:
        with self._cv:
            return self._version, self._data

    def wait(self, seen: int, timeout: float) -> tuple[int, bytes]:
        """The newest snapshot once its version is past `seen`, or the same one after `timeout`."""
        with self._cv:
            self._cv.wait_for(lambda: self._version > seen or self.closed, timeout)
            return self._version, self._data

    def close(self) -> None:
        with self._cv:
            self.closed = True
            self._cv.notify_all()


def handler_for(hub: Hub) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        server_version = "fleet-dashboard"

        def do_GET(self) -> None:  # the name http.server calls
            path = self.path.split("?", 1)[0]
            if path in FILES:
                name, ctype = FILES[path]
                self._send(HTTPStatus.OK, ctype, (STATIC / name).read_bytes())
            elif path == "/api/view":
                self._send(HTTPStatus.OK, "application/json", hub.latest()[1])
            elif path == "/api/events":
                self._stream()
            else:
                self._send(HTTPStatus.NOT_FOUND, "text/plain; charset=utf-8",
                           b"not found: the dashboard serves /, /api/view and /api/events\n")

        def _send(self, status: HTTPStatus, ctype: str, body: bytes) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _stream(self) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "keep-alive")
            self.end_headers()
            seen = -1  # the current snapshot goes out first, then each newer one
            try:
                self.wfile.write(b"retry: 1000\n\n")
                while not hub.closed:
                    version, data = hub.wait(seen, KEEPALIVE_S)
                    if hub.closed:
                        break
                    if version == seen:
                        self.wfile.write(b": keepalive\n\n")
                    else:
                        seen = version
                        self.wfile.write(b"id: %d\nevent: view\ndata: %s\n\n" % (version, data))
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError):
                pass  # the page went away
            self.close_connection = True

        def log_message(self, format: str, *args: object) -> None:
            log.debug("%s " + format, self.address_string(), *args)

    return Handler


def serve(hub: Hub, host: str, port: int) -> ThreadingHTTPServer:
    """Binds the server (not yet serving). A taken port falls back to a free one, logged, so that a
    second site on one machine (or a test run beside a `fleet up`) still gets its dashboard."""
    try:
        server = ThreadingHTTPServer((host, port), handler_for(hub))
    except OSError as e:
        if e.errno != errno.EADDRINUSE or port == 0:
            raise
        server = ThreadingHTTPServer((host, 0), handler_for(hub))
        log.warning("port %d on %s is taken; serving on port %d instead", port, host, server.server_address[1])
    server.daemon_threads = True  # SSE streams never hold up the stop
    return server
