"""The pick page's HTTP server: the standard library's `http.server` in a background thread.

It serves the page (`render_page`) and takes the person's choice (POST ``/save``), checks it
and writes a `Placement` JSON (strategy ``"manual"``). It listens on the loopback interface
127.0.0.1 only, so nobody else on the network can reach it, and answers only requests whose
Host is 127.0.0.1 or localhost (no DNS rebinding).

It is hardened against what a hostile local page or program could send: a request body is
at most `MAX_BODY` bytes (413 above), a connection that sends nothing for
`REQUEST_TIMEOUT_S` seconds is dropped, and a body that is not acceptable JSON (a number
beyond Python's int-string limit, nesting deeper than the parser's recursion limit, bad
UTF-8) is a 400 with a short JSON error. No request prints a traceback; the server keeps
serving.
"""

from __future__ import annotations

import json
import math
import socket
import sys
import threading
import time
import webbrowser
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from ...placement.placement import Placement
from .data import PickData, build_pick_data, check_motion_seconds, default_out
from .page import render_page

#: The only interface the picker listens on.
HOST = "127.0.0.1"
#: Largest request body the server reads (bytes); a placement is far smaller. Larger: 413.
MAX_BODY = 1 << 16
#: Seconds a connection may stay silent (while the request line, headers or body are due)
#: before the server drops it, so an idle or slow client cannot hold a handler thread.
REQUEST_TIMEOUT_S = 15.0
#: Longest error text put in a JSON answer (characters).
MAX_ERROR_CHARS = 200


def check_port(port: int) -> int:
    """``port`` as an int if it is a TCP port number in [0, 65535] (0: any free one)."""
    if isinstance(port, bool) or not isinstance(port, (int, np.integer)) or not 0 <= port <= 65535:
        raise ValueError(f"port must be an integer in [0, 65535] (0: any free port), got {port!r}")
    return int(port)


class PickServer:
    """A running picker: the HTTP server on 127.0.0.1 in a background thread.

    Attributes:
        host, port: where it listens (``port`` is the bound one, also when 0 was asked for).
        url: the page address to open.
        out: where the placement is written.
        placement: the saved `Placement`, None until a save succeeded.
        data: the `PickData` the page shows.

    Use `stop` (idempotent) to end it, `wait` to block until it ended; as a context manager it
    stops on exit. With ``exit_after_save`` it stops by itself shortly after a successful save;
    with ``timeout_s`` after that many seconds. ``request_timeout_s`` (> 0): a connection
    silent for that long is dropped (default `REQUEST_TIMEOUT_S`).
    """

    def __init__(
        self,
        data: PickData,
        out: str | Path,
        port: int = 0,
        participant: str | None = None,
        exit_after_save: bool = False,
        timeout_s: float | None = None,
        request_timeout_s: float = REQUEST_TIMEOUT_S,
    ) -> None:
        if not (isinstance(request_timeout_s, (int, float)) and 0 < request_timeout_s < 1e6):
            raise ValueError(f"request_timeout_s must be > 0 seconds, got {request_timeout_s!r}")
        if timeout_s is not None and not (
            isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s)
        ):
            raise ValueError(f"timeout_s must be a finite number of seconds, got {timeout_s!r}")
        port = check_port(port)
        self.request_timeout_s = float(request_timeout_s)
        self.data = data
        self.out = Path(out)
        self.participant = participant
        self.exit_after_save = exit_after_save
        self.placement: Placement | None = None
        self.started_at = time.time()
        self.timed_out = False
        self._page = render_page(data, participant).encode("utf-8")
        self._lock = threading.Lock()
        self._stopping = False
        self._stopped = threading.Event()
        self._saved = threading.Event()
        try:
            self._httpd = _QuietHTTPServer((HOST, int(port)), _make_handler(self))
        except OSError as e:
            raise ValueError(f"cannot listen on {HOST}:{port}: {e.strerror or e}") from None
        self._httpd.daemon_threads = True
        self.host, self.port = self._httpd.server_address[:2]
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, name="softsense-pick", daemon=True
        )
        self._thread.start()
        self._timer: threading.Timer | None = None
        if timeout_s is not None and timeout_s > 0:
            self._timer = threading.Timer(timeout_s, self._on_timeout)
            self._timer.daemon = True
            self._timer.start()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    @property
    def saved(self) -> bool:
        """Whether a placement was saved."""
        return self._saved.is_set()

    @property
    def running(self) -> bool:
        return not self._stopped.is_set()

    def _on_timeout(self) -> None:
        self.timed_out = True
        self.stop()

    def stop(self) -> None:
        """Stop serving and close the socket (safe to call more than once, from any thread
        but a request handler's own, which should use a timer as `save` does)."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
        if self._timer is not None:
            self._timer.cancel()
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)
        self._stopped.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the server stopped (or ``timeout`` s passed); True if it stopped."""
        return self._stopped.wait(timeout)

    def __enter__(self) -> PickServer:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def page(self) -> bytes:
        """The HTML page, UTF-8."""
        return self._page

    def save(self, payload: object) -> Placement:
        """Validate a request ``payload`` (``{"indices": [...], "participant": "..."}``) and
        write the placement to `out`. Raises ``ValueError`` naming the problem."""
        if not isinstance(payload, dict):
            raise ValueError("expected a JSON object with 'indices'")
        indices = payload.get("indices")
        n, budget = self.data.num_candidates, self.data.budget
        if not isinstance(indices, list) or not all(
            isinstance(i, int) and not isinstance(i, bool) for i in indices
        ):
            raise ValueError("'indices' must be a list of integer candidate indices")
        if len(set(indices)) != len(indices):
            raise ValueError(f"candidate indices must be unique, got {sorted(indices)}")
        if len(indices) != budget:
            raise ValueError(f"choose exactly {budget} sensors, got {len(indices)}")
        bad = [i for i in indices if not 0 <= i < n]
        if bad:
            raise ValueError(f"candidate index {bad[0]} is outside [0, {n})")
        participant = payload.get("participant")
        if not isinstance(participant, str) or not participant.strip():
            participant = self.participant
        idx = sorted(indices)
        placement = Placement(
            indices=idx,
            budget=budget,
            strategy="manual",
            robot=self.data.robot,
            rest_positions=self.data.rest_positions[idx].tolist(),
            settings={
                "tool": "softsense pick",
                "participant": participant.strip()[:200] if participant else None,
                "num_candidates": n,
                "candidate_seed": 0,
                "particles": self.data.candidates[idx].tolist(),
                "seconds_to_choose": round(time.time() - self.started_at, 1),
                "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            },
        )
        with self._lock:
            if self._stopping:
                raise ValueError("the picker is shutting down")
            placement.save(self.out)
            self.placement = placement
            self._saved.set()
        if self.exit_after_save:
            # Give the handler time to send its answer before the server goes away.
            t = threading.Timer(0.3, self.stop)
            t.daemon = True
            t.start()
        return placement


class _QuietHTTPServer(ThreadingHTTPServer):
    """A `ThreadingHTTPServer` that prints no traceback for a request gone wrong: a client
    that went away or timed out is ignored, anything else is one line on stderr."""

    daemon_threads = True

    def handle_error(self, request, client_address) -> None:
        err = sys.exc_info()[1]
        if isinstance(err, (ConnectionError, TimeoutError, socket.timeout)):
            return
        text = " ".join(f"{type(err).__name__}: {err}".split())[:MAX_ERROR_CHARS]
        print(f"softsense pick: a request failed ({text}); still serving", file=sys.stderr)


def _short(text: str) -> str:
    """One line of at most `MAX_ERROR_CHARS` characters."""
    text = " ".join(str(text).split())
    return text if len(text) <= MAX_ERROR_CHARS else text[: MAX_ERROR_CHARS - 3] + "..."


def _make_handler(server: PickServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        """GET / -> the page; POST /save -> validate and write the placement."""

        server_version = "softsense-pick"
        protocol_version = "HTTP/1.1"
        # Socket timeout (s) of each connection: `StreamRequestHandler.setup` applies it, and
        # `handle_one_request` closes the connection quietly when a read times out.
        timeout = server.request_timeout_s

        def log_message(self, format: str, *args) -> None:
            pass  # keep the terminal for what the CLI prints

        def _send(self, status: int, body: bytes, content_type: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            if self.close_connection:
                self.send_header("Connection", "close")
            self.end_headers()
            self.wfile.write(body)
            self.wfile.flush()

        def _json(self, status: int, obj: dict) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _refuse(self, status: int, error: str) -> None:
            """Answer an error before the request body was read: the unread body would be
            taken for the next request, so the connection closes after the answer."""
            self.close_connection = True
            self._json(status, {"ok": False, "error": error})

        def _host_ok(self) -> bool:
            # Refuse other Host names (DNS rebinding: a web site resolving its name to us).
            host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
            return host in ("127.0.0.1", "localhost")

        def do_GET(self) -> None:
            if not self._host_ok():
                self._json(HTTPStatus.FORBIDDEN, {"ok": False, "error": "bad Host header"})
                return
            path = self.path.split("?", 1)[0]
            if path in ("/", "/index.html"):
                self._send(HTTPStatus.OK, server.page(), "text/html; charset=utf-8")
            elif path == "/favicon.ico":
                self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
            else:
                self._json(HTTPStatus.NOT_FOUND, {"ok": False, "error": "not found"})

        def do_POST(self) -> None:
            if not self._host_ok():
                self._refuse(HTTPStatus.FORBIDDEN, "bad Host header")
                return
            if self.path.split("?", 1)[0] != "/save":
                self._refuse(HTTPStatus.NOT_FOUND, "not found")
                return
            # A JSON content type cannot be sent cross-site without a CORS preflight, which
            # this server never grants: other web pages cannot save on a participant's behalf.
            ctype = (self.headers.get("Content-Type") or "").split(";", 1)[0].strip().lower()
            if ctype != "application/json":
                self._refuse(
                    HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send the placement as application/json"
                )
                return
            # Only plain digits: int() would also take "+5", " 5", "5_000" and a 5000-digit
            # string would raise; the length of the digit string bounds the value first.
            raw_length = (self.headers.get("Content-Length") or "").strip()
            digits = raw_length.lstrip("0")
            if not (raw_length.isascii() and raw_length.isdigit()) or not digits:
                self._refuse(HTTPStatus.BAD_REQUEST, "bad request size (send a Content-Length)")
                return
            length = int(digits) if len(digits) <= 12 else MAX_BODY + 1
            if length > MAX_BODY:
                self._refuse(
                    HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                    f"request body above the {MAX_BODY}-byte limit",
                )
                return
            body = self.rfile.read(length)
            if len(body) < length:  # the client closed early
                self.close_connection = True
                return
            try:
                payload = json.loads(body)
            except RecursionError:
                self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "error": "JSON nested too deeply"})
                return
            except ValueError as e:  # JSONDecodeError, bad UTF-8, a number beyond int limits
                self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "error": _short(f"not JSON: {e}")})
                return
            try:
                server.save(payload)
            except (ValueError, RecursionError) as e:
                self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "error": _short(e)})
                return
            except OSError as e:
                self._json(
                    HTTPStatus.INTERNAL_SERVER_ERROR,
                    {"ok": False, "error": _short(f"cannot write {server.out}: {e}")},
                )
                return
            self._json(
                HTTPStatus.OK,
                {
                    "ok": True,
                    "path": str(server.out.resolve()),
                    "stopping": server.exit_after_save,
                },
            )

    return Handler


def serve_picker(
    robot_name: str,
    budget: int,
    out: str | Path | None = None,
    port: int = 0,
    open_browser: bool = False,
    participant: str | None = None,
    exit_after_save: bool = False,
    timeout_s: float | None = None,
    motion_s: float | None = None,
    cache_dir: str | Path | None = None,
    device: str | None = None,
    progress: bool = False,
    request_timeout_s: float = REQUEST_TIMEOUT_S,
) -> PickServer:
    """Build the page for ``robot_name`` and tau = ``budget`` and serve it on 127.0.0.1.

    Args:
        out: placement JSON to write (default ``ROBOT-tauN.json`` in the working directory).
        port: TCP port; 0 picks a free one (see the returned server's ``port`` / ``url``).
        open_browser: open the page in the default web browser.
        participant: stored in the placement's ``settings["participant"]`` (the page may
            override it with a name typed in).
        exit_after_save: stop by itself shortly after the first successful save.
        timeout_s: stop by itself after this many seconds (None: never).
        motion_s: simulated seconds of the motion video (default `motion_seconds`, 0: none);
            the video is cached in ``cache_dir`` (default ``<tmp>/softsense-pick``).
        device: Warp device for the motion simulation (default: cuda if present).
        progress: show a progress bar on stderr while simulating the motion.
        request_timeout_s: drop a connection silent for this many seconds.

    Returns:
        The running `PickServer`; call ``stop()`` (or use it as a context manager) to end it.

    Raises:
        ValueError: a bad argument (checked before the page is built), or the port is taken.
    """
    check_port(port)
    check_motion_seconds(motion_s)
    if not (isinstance(request_timeout_s, (int, float)) and request_timeout_s > 0):
        raise ValueError(f"request_timeout_s must be > 0 seconds, got {request_timeout_s!r}")
    data = build_pick_data(
        robot_name, budget, motion_s=motion_s, cache_dir=cache_dir, device=device, progress=progress
    )
    server = PickServer(
        data,
        default_out(robot_name, data.budget) if out is None else out,
        port=port,
        participant=participant,
        exit_after_save=exit_after_save,
        timeout_s=timeout_s,
        request_timeout_s=request_timeout_s,
    )
    if open_browser:
        try:
            webbrowser.open(server.url)
        except Exception as e:  # no browser is not an error: the URL is printed
            print(f"softsense: could not open a browser ({e})", file=sys.stderr)
    return server
