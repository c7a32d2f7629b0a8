"""The studio's HTTP layer: a JSON API over a :class:`~vptorch.teach.TeachingSession` and the
static page, on the standard library's ``ThreadingHTTPServer`` (no dependency, no build step;
one session per process needs no framework).

API (all bodies JSON; every response is JSON but the static files):

- ``GET /api/state``: the session's :meth:`~vptorch.teach.TeachingSession.state`.
- ``GET /api/log``: the teaching log, a list of actions.
- ``POST /api/via-points`` ``{"time", "position", "variance"[, "dofs", "context"]}``;
  ``POST /api/undo``, ``/api/redo``, ``/api/reset``; ``POST /api/learn`` ``{"iterations"}``;
  ``POST /api/pause``; ``POST /api/context`` ``{"rotation", "scale_x", "scale_y"}`` (or
  ``null``); ``POST /api/correction-prior`` ``{"prior"[, "radius"]}`` (how later via-points
  condition a learnt policy, :meth:`~vptorch.teach.TeachingSession.set_correction_prior`).
  Each answers with the new state.
- A bad request answers 400 ``{"error": message, "field": name}`` and changes nothing.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib.resources import files

from .._checks import check_positive
from .session import TeachingSession
from .task import TeachingError

__all__ = ["StudioServer", "serve"]

MAX_BODY = 1 << 20
# An oversized body is read and dropped up to this size before the 400 goes out: a client
# still sending would otherwise meet a reset (broken pipe) instead of the answer.
DRAIN_LIMIT = 16 * MAX_BODY
STATIC = {"/": "index.html", "/index.html": "index.html", "/app.js": "app.js",
          "/style.css": "style.css"}
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
         ".css": "text/css; charset=utf-8"}


class _Handler(BaseHTTPRequestHandler):
    server: StudioServer
    protocol_version = "HTTP/1.1"

    def setup(self) -> None:
        super().setup()
        self.connection.settimeout(self.server.request_timeout)  # every read and write

    def log_message(self, format, *args) -> None:  # noqa: A002 (the base class's name)
        if self.server.verbose:
            super().log_message(format, *args)

    # ------------------------------------------------------------------ responses
    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, payload) -> None:
        self._send(status, json.dumps(payload).encode(), "application/json")

    def _error(self, status: int, message: str, field: str | None = None) -> None:
        self._json(status, {"error": message, "field": field})

    # ------------------------------------------------------------------ routes
    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        session = self.server.session
        path = self.path.split("?", 1)[0]
        if path == "/api/state":
            self._json(200, session.state())
        elif path == "/api/log":
            self._json(200, session.log)
        elif path in STATIC:
            name = STATIC[path]
            body = (files("vptorch.teach") / "static" / name).read_bytes()
            self._send(200, body, TYPES[name[name.rindex("."):]])
        else:
            self._error(404, f"no such page {path!r}")

    def do_POST(self) -> None:  # noqa: N802
        path = self.path.split("?", 1)[0]
        action = ACTIONS.get(path)
        if action is None:
            self._error(404, f"no such endpoint {path!r}; see GET /api/state")
            return
        try:
            body = self._body()
            action(self.server.session, body)
        except TeachingError as err:
            self._error(400, str(err), err.field)
            return
        except Exception as err:  # a bug: answer it rather than drop the connection
            self._error(500, f"internal error ({type(err).__name__}: {err}); please report it")
            raise
        self._json(200, self.server.session.state())

    def _body(self):
        length = self.headers.get("Content-Length")
        try:
            length = int(length or 0)
        except ValueError:
            raise TeachingError("Content-Length must be an integer", "body") from None
        if length < 0:  # read(-1) would wait for the client to close
            self.close_connection = True
            raise TeachingError(f"Content-Length must be >= 0, got {length}", "body")
        if length > MAX_BODY:
            self._discard(length)
            raise TeachingError(f"the body is larger than {MAX_BODY} bytes", "body")
        try:
            raw = self.rfile.read(length) if length else b""
        except TimeoutError:  # a client that stalls mid-body keeps no thread
            self.close_connection = True
            waited = self.server.request_timeout
            raise TeachingError(f"the body did not arrive within {waited:g} s (Content-Length "
                                f"{length})", "body") from None
        if not raw.strip():
            return None
        try:
            return json.loads(raw, parse_constant=_reject_constant,
                              object_pairs_hook=_unique_keys)
        except TeachingError:  # NaN, or a repeated key: said as such
            raise
        except (ValueError, UnicodeDecodeError) as err:
            raise TeachingError(f"the body is not valid JSON ({err})", "body") from None
        except RecursionError:
            raise TeachingError("the body nests too deeply to be a studio request",
                                "body") from None

    def _discard(self, length: int) -> None:
        """Drop an oversized body unread (up to ``DRAIN_LIMIT`` bytes); the connection then
        closes, since what follows a body cut short is not a request."""
        self.close_connection = True
        remaining = min(length, DRAIN_LIMIT)
        while remaining > 0:
            try:
                chunk = self.rfile.read(min(remaining, 1 << 16))
            except TimeoutError:
                break
            if not chunk:
                break
            remaining -= len(chunk)

    def do_PUT(self) -> None:  # noqa: N802
        self._error(405, "use GET for /api/state and /api/log, POST for actions")

    do_DELETE = do_PATCH = do_PUT  # noqa: N815


def _reject_constant(name: str):
    raise TeachingError(f"{name} is not a number the studio accepts", "body")


def _unique_keys(pairs: list) -> dict:
    """A JSON object as a dict, refusing a repeated key (json would keep its last value)."""
    seen = set()
    for key, _ in pairs:
        if key in seen:
            raise TeachingError(f"the body gives {key!r} twice", key)
        seen.add(key)
    return dict(pairs)


def _no_body(body, what: str) -> None:
    if body not in (None, {}):
        raise TeachingError(f"{what} takes no body (or {{}})", "body")


def _learn(session: TeachingSession, body) -> None:
    if not isinstance(body, dict) or set(body) != {"iterations"}:
        raise TeachingError('learn takes {"iterations": n}', "iterations")
    session.learn(body["iterations"])


def _context(session: TeachingSession, body) -> None:
    session.set_context(body)


def _bodiless(action: str):
    """The request handler of a session action that takes no body (``undo``, ``pause``, …)."""

    def act(session: TeachingSession, body) -> None:
        _no_body(body, action)
        getattr(session, action)()

    return act


ACTIONS = {
    "/api/via-points": lambda s, body: s.add_via_point(body),
    "/api/undo": _bodiless("undo"),
    "/api/redo": _bodiless("redo"),
    "/api/reset": _bodiless("reset"),
    "/api/learn": _learn,
    "/api/pause": _bodiless("pause"),
    "/api/context": _context,
    "/api/correction-prior": lambda s, body: s.set_correction_prior(body),
}


class StudioServer(ThreadingHTTPServer):
    """Serves one session. ``port=0`` picks a free port (see :attr:`url`).

    ``timeout`` (seconds) is how long a connection may stay silent, mid-request or idle
    between requests, before it is closed: a stalled client keeps no thread.
    """

    daemon_threads = True

    def __init__(self, session: TeachingSession, *, host: str = "127.0.0.1", port: int = 0,
                 verbose: bool = False, timeout: float = 60.0) -> None:
        self.session, self.verbose = session, verbose
        # Not BaseServer.timeout, which is handle_request()'s own wait.
        self.request_timeout = check_positive(timeout, "timeout")
        super().__init__((host, int(port)), _Handler)

    @property
    def url(self) -> str:
        """Where the studio's page is served (``http://host:port``)."""
        host, port = self.server_address[:2]
        return f"http://{host!s}:{port}"

    def start(self) -> threading.Thread:
        """Serve in a background thread (for tests and notebooks)."""
        # A 50 ms poll: stop() returns within it (serve_forever's 0.5 s default was half a
        # second per studio test).
        thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.05},
                                  daemon=True)
        thread.start()
        return thread

    def stop(self, *, close_session: bool = True) -> None:
        """Stop serving and close the session (its running learning and its log).

        A closed session refuses further actions; ``close_session=False`` keeps it open,
        to go on teaching it from Python (or serve it again).
        """
        self.shutdown()
        self.server_close()
        if close_session:
            self.session.close()


def serve(session: TeachingSession, *, host: str = "127.0.0.1", port: int = 0,
          verbose: bool = False, timeout: float = 60.0) -> StudioServer:
    """A started :class:`StudioServer`."""
    server = StudioServer(session, host=host, port=port, verbose=verbose, timeout=timeout)
    server.start()
    return server
