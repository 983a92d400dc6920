"""Who may drive the dashboard: the served Origin and a per-launch token, checked at the websocket handshake.

viser 1.1.1 serves its page and its websocket on one port through ``websockets.asyncio.server.serve``, with
a ``process_request`` hook that serves the page's files and lets every websocket upgrade through, from any
Origin. ``start_guarded`` wraps that hook (viser's code is not copied: its hook still serves every file) with
``Guard.process_request``, which

- refuses a websocket handshake (HTTP 403) unless its ``Origin`` is the dashboard's own (``http://`` + the
  address it is served on) and it carries this launch's token, as a cookie or as ``?token=`` on the socket
  URL (viser's page drops the page's query string when it opens the socket, so the browser uses the cookie);
- answers ``GET /?token=T`` (the URL printed at start) with a redirect to ``/`` that sets the cookie
  (``HttpOnly; SameSite=Strict``, named after the port so two dashboards on one host do not clash);
- answers ``GET /`` without a valid cookie with a one-paragraph 401 page saying which URL to open.

The Origin check stops a page from another site, or from another port of this host (which counts as the
same *site* for cookies), from using the operator's cookie. The token stops a page that reaches the port
under another name (DNS rebinding) and any local program that does not know the token. Static files stay
public: they are viser's client, the same for everyone.
"""

from __future__ import annotations

import hmac
import http
import http.cookies
import secrets
import sys
import threading
import weakref
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

TOKEN_PARAM = "token"
WILDCARD_HOSTS = ("0.0.0.0", "", "::")
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")

_guards: weakref.WeakKeyDictionary[Any, Guard] = weakref.WeakKeyDictionary()  # viser server -> its guard
_install_lock = threading.Lock()


def _url_host(host: str) -> str:
    """``host`` as it appears in a URL (IPv6 literals in brackets)."""
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def is_loopback_host(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    import ipaddress

    h = host.strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


class Guard:
    """The gate in front of one dashboard: its bind address and this launch's token (``secrets``, 32 chars)."""

    def __init__(self, host: str, token: str | None = None, log: Callable[[str], None] | None = None):
        self.host = host
        self.token = token or secrets.token_urlsafe(24)
        self.installed = False
        self.refused = 0  # websocket handshakes refused so far
        self._log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self._logged: set[str] = set()

    # -- what is allowed ------------------------------------------------------------------------------------
    @staticmethod
    def cookie_name(port: int) -> str:
        return f"seres-hil-token-{port}"

    def origins(self, port: int, host_header: str | None) -> set[str]:
        """Origins accepted on a connection to local ``port``: ``http://`` + the served address (lower case).

        Bound to one address: that address (and, on loopback, ``127.0.0.1``, ``localhost`` and ``[::1]``).
        Bound to all addresses: the ``Host`` the browser asked for (any page of this dashboard) — the token
        then stands alone against a page reaching the port under another name.
        """
        names: set[str] = set()
        if self.host in WILDCARD_HOSTS:
            names.update(LOOPBACK_NAMES)
            if host_header:
                names.add(
                    host_header.strip().lower().rsplit(":", 1)[0]
                    if not host_header.strip().endswith("]")
                    else host_header.strip().lower()
                )
        else:
            names.add(_url_host(self.host).lower())
            if is_loopback_host(self.host):
                names.update(LOOPBACK_NAMES)
        out = {f"http://{n}:{port}" for n in names}
        if port == 80:
            out |= {f"http://{n}" for n in names}
        return out

    def token_ok(self, candidate: str | None) -> bool:
        return bool(candidate) and hmac.compare_digest(str(candidate).encode(), self.token.encode())

    def _cookie_token(self, headers: Any, port: int) -> str | None:
        jar: http.cookies.SimpleCookie = http.cookies.SimpleCookie()
        for value in headers.get_all("Cookie"):
            try:
                jar.load(value)
            except http.cookies.CookieError:
                continue
        morsel = jar.get(self.cookie_name(port))
        return morsel.value if morsel is not None else None

    def refusal(self, request: Any, port: int) -> str | None:
        """Why a websocket handshake on local ``port`` is refused, or None if it may proceed."""
        origin = (request.headers.get("Origin") or "").strip().lower()
        if not origin:
            return "no Origin header (the dashboard accepts its own page only)"
        if origin not in self.origins(port, request.headers.get("Host")):
            return f"Origin {origin[:80]} is not this dashboard's page"
        query = dict(parse_qsl(urlsplit(request.path).query))
        if not (self.token_ok(query.get(TOKEN_PARAM)) or self.token_ok(self._cookie_token(request.headers, port))):
            return "no valid token (open the URL printed by seres-hil ui, with its ?token=)"
        return None

    # -- the hook -------------------------------------------------------------------------------------------
    def wrap(self, inner: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
        """``process_request`` that checks websocket upgrades and the token, then defers to ``inner``."""

        def process_request(connection: Any, request: Any) -> Any:
            port = int(connection.local_address[1])
            if "websocket" in (request.headers.get("Upgrade") or "").lower():
                why = self.refusal(request, port)
                if why is not None:
                    self.refused += 1
                    self._note(f"seres-hil ui: refused a websocket connection: {why}")
                    return connection.respond(http.HTTPStatus.FORBIDDEN, f"Refused: {why}.\n")
                return inner(connection, request)
            parts = urlsplit(request.path)
            query = parse_qsl(parts.query, keep_blank_values=True)
            given = [v for k, v in query if k == TOKEN_PARAM]
            if given:
                if not self.token_ok(given[-1]):
                    return connection.respond(
                        http.HTTPStatus.FORBIDDEN,
                        "Wrong token: open the URL that "
                        "seres-hil ui (or demo) printed when it started, with its "
                        "?token=; the token changes at every launch.\n",
                    )
                rest = urlencode([(k, v) for k, v in query if k != TOKEN_PARAM])
                resp = connection.respond(http.HTTPStatus.SEE_OTHER, "Opening the dashboard.\n")
                resp.headers["Location"] = (parts.path or "/") + (f"?{rest}" if rest else "")
                resp.headers["Set-Cookie"] = f"{self.cookie_name(port)}={self.token}; Path=/; HttpOnly; SameSite=Strict"
                resp.headers["Cache-Control"] = "no-store"
                resp.headers["Referrer-Policy"] = "no-referrer"
                return resp
            if parts.path in ("", "/", "/index.html") and not self.token_ok(self._cookie_token(request.headers, port)):
                return connection.respond(
                    http.HTTPStatus.UNAUTHORIZED,
                    "This seres-hil dashboard needs its "
                    "token: open the URL printed by seres-hil ui (or demo) when it "
                    "started, the one with ?token=.\n",
                )
            return inner(connection, request)

        return process_request

    def _note(self, line: str) -> None:
        if line not in self._logged and len(self._logged) < 100:  # one line per distinct reason, not a flood
            self._logged.add(line)
            self._log(line)


def start_guarded(factory: Callable[[], Any], guard: Guard) -> Any:
    """Run ``factory()`` (which builds a ``viser.ViserServer``) with ``guard`` in front of its websocket.

    The seam: viser's server thread calls ``websockets.asyncio.server.serve(..., process_request=HOOK)``
    while ``ViserServer()`` waits for it to bind. For that while, ``serve`` is replaced by a wrapper that
    hands ``serve`` ``guard.wrap(HOOK)`` instead (only for a call that passes a hook: viser's). The original
    is restored before this returns. If no call was wrapped (a viser that starts differently), the server is
    stopped and RuntimeError raised: the dashboard never runs unguarded.
    """
    import websockets.asyncio.server as ws_server

    with _install_lock:
        original = ws_server.serve

        def serve(*args: Any, **kwargs: Any) -> Any:
            hook = kwargs.get("process_request")
            if hook is not None:
                kwargs["process_request"] = guard.wrap(hook)
                guard.installed = True
            return original(*args, **kwargs)

        ws_server.serve = serve  # type: ignore[assignment,misc]
        try:
            server = factory()
        finally:
            ws_server.serve = original  # type: ignore[misc]
    if not guard.installed:
        server.stop()
        raise RuntimeError(
            "could not put the origin and token check in front of viser's websocket "
            "(viser no longer starts through websockets.asyncio.server.serve); refusing to serve"
        )
    _guards[server] = guard
    return server


def guard_of(server: Any) -> Guard | None:
    """The guard ``start_guarded`` put in front of ``server`` (None for a server started without one)."""
    return _guards.get(server)


def url_with_token(base: str, guard: Guard | None) -> str:
    """``base`` (``http://host:port/``) with ``?token=`` appended: the URL to open."""
    return base if guard is None else f"{base}?{TOKEN_PARAM}={guard.token}"
