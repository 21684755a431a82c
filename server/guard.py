"""The gate in front of every route and websocket of the dashboard: one pure-ASGI middleware.

In this order, for HTTP requests and websocket handshakes alike:

1. **Host**: the ``Host`` header must name this server: a loopback name (``127.0.0.1``,
   ``localhost``, ``[::1]``) or the address the connection came in on, with the port it came
   in on, or a name given by ``cm4rasse serve --allow-host``. Anything else is a page that
   reached loopback by DNS rebinding, or a misdirected request: 403.
2. **Origin**: a request that changes state (POST, PUT, DELETE, PATCH) and every websocket,
   when it names the page it comes from (browsers always do), must come from a page of an
   allowed host (``http://HOST:PORT`` as in 1): 403 otherwise.
3. **JSON only**: a request that changes state must be ``Content-Type: application/json``,
   with a body or without one (415): a cross-site form cannot send that type, and a script
   of another site cannot either without a preflight that this server never grants.
4. **Path parts**: a URL path component over 255 bytes names no file: 404, before any route
   touches the file system with it.
5. **Token** (when the server has one): everything under ``/api`` but ``/api/health`` and
   ``/api/config``, and the 3D views under ``/viser/``, need it: as the ``X-Cm4rasse-Token``
   header, as ``?token=``, or as the session cookie that a page load with the right
   ``?token=`` sets (HttpOnly, SameSite=Strict, no expiry: it ends with the browser session;
   its value is keyed by the server run, so a restarted server voids it). Without it: 401,
   and a websocket is accepted and closed with 1008. The page shells stay public.

A handshake refused by 1-4 is closed before it is accepted: the client sees HTTP 403.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterable
from urllib.parse import urlsplit

from starlette.requests import HTTPConnection
from starlette.responses import JSONResponse
from starlette.types import Scope

from server.auth import cookie_value, token_matches

LOOPBACK = frozenset({"127.0.0.1", "localhost", "::1"})
MUTATING = frozenset({"POST", "PUT", "DELETE", "PATCH"})
PUBLIC = frozenset({"/api/health", "/api/config"})
GUARDED = ("/api/", "/viser/")
COOKIE = "cm4rasse_token"
TOKEN_HEADER = "x-cm4rasse-token"
MAX_PART = 255  # bytes: the longest file name of the usual file systems
WS_POLICY = 1008  # websocket close code (RFC 6455): policy violation
DEFAULT_PORTS = {"http": 80, "ws": 80, "https": 443, "wss": 443}
NO_TOKEN = "missing or wrong token (X-Cm4rasse-Token header, ?token= or the session cookie)"


def host_and_port(netloc: str) -> tuple[str, int | None] | None:
    """``name[:port]`` (an IPv6 address in brackets) as (lower-case name, port or None); None
    when it is no plain host (user info, a path, a bad port)."""
    if not netloc or any(c in netloc for c in "@/?#\\ \t"):
        return None
    try:
        parts = urlsplit(f"//{netloc}")
        port = parts.port
    except ValueError:
        return None
    return (parts.hostname, port) if parts.hostname else None


def too_long(path: str) -> bool:
    """Whether a component of the ``/``-separated ``path`` is over :data:`MAX_PART` bytes."""
    return any(len(part.encode(errors="surrogatepass")) > MAX_PART for part in path.split("/"))


def media_type(content_type: str | None) -> str:
    """``application/json`` of ``application/json; charset=utf-8``; empty when there is none."""
    return (content_type or "").split(";")[0].strip().lower()


Hosts = tuple[frozenset[str], frozenset[tuple[str, int]]]


def allowed_hosts(items: Iterable[str] = ()) -> Hosts:
    """The names allowed on the bound port (loopback's and each ``NAME`` of ``items``) and the
    (name, port) pairs allowed as they are (each ``NAME:PORT``); ValueError for an item that
    is no host name."""
    names, exact = set(LOOPBACK), set()
    for item in items:
        parsed = host_and_port(item)
        if parsed is None:
            raise ValueError(f"{item!r} is not a host name (NAME or NAME:PORT)")
        if parsed[1] is None:
            names.add(parsed[0])
        else:
            exact.add(parsed)
    return frozenset(names), frozenset(exact)


class Guard:
    """The ASGI middleware of this module's checks, for ``token`` (None: none is due) and the
    ``hosts`` of :func:`allowed_hosts`."""

    def __init__(self, app, token: str | None = None, hosts: Hosts | None = None) -> None:
        self.app, self.token = app, token
        self.cookie = None if token is None else cookie_value(token, secrets.token_bytes(32))
        self.names, self.exact = allowed_hosts() if hosts is None else hosts

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        conn = HTTPConnection(scope)
        refusal = self._refusal(scope, conn)
        if refusal is not None:
            return await _refuse(scope, receive, send, *refusal)
        if self.token is not None and _guarded(scope["path"]) and not self._has_token(conn):
            return await _no_token(scope, receive, send)
        if self.token is not None and token_matches(conn.query_params.get("token"), self.token):
            send = self._setting_cookie(send)
        await self.app(scope, receive, send)

    def _allowed(self, scope, netloc: str, scheme: str) -> bool:
        """Whether ``netloc`` names this server: by a known name on the port the connection
        came in on (or the address it came in on), or by a name allowed with its port."""
        parsed = host_and_port(netloc)
        if parsed is None:
            return False
        name, port = parsed[0], parsed[1] or DEFAULT_PORTS.get(scheme, 80)
        if (name, port) in self.exact:
            return True
        server = scope.get("server")
        if server is None:  # a Unix socket: no address to compare with
            return name in self.names
        bound, bound_port = str(server[0]).lower(), server[1]
        return port == bound_port and (name in self.names or name == bound)

    def _allowed_origin(self, scope, origin: str) -> bool:
        try:
            parts = urlsplit(origin)
        except ValueError:
            return False
        return (
            parts.scheme in ("http", "https")
            and parts.path in ("", "/")
            and self._allowed(scope, parts.netloc, parts.scheme)
        )

    def _refusal(self, scope: Scope, conn: HTTPConnection) -> tuple[int, str] | None:
        """Checks 1-4: the status and message of a refusal, or None."""
        raw: str = scope["scheme"]
        scheme = {"ws": "http", "wss": "https"}.get(raw, raw)
        if not self._allowed(scope, conn.headers.get("host", ""), scheme):
            return 403, "this server does not answer to that Host (cm4rasse serve --allow-host)"
        method = scope.get("method")  # none for a websocket
        origin = conn.headers.get("origin")
        if (method is None or method in MUTATING) and origin is not None:
            if not self._allowed_origin(scope, origin):
                return 403, "a request of a page of another origin"
        json_body = media_type(conn.headers.get("content-type")) == "application/json"
        if method in MUTATING and not json_body:
            return 415, "a request that changes state must be Content-Type: application/json"
        if too_long(scope["path"]):
            return 404, f"no such path: a path component over {MAX_PART} bytes"
        return None

    def _has_token(self, conn: HTTPConnection) -> bool:
        given = (conn.headers.get(TOKEN_HEADER), conn.query_params.get("token"))
        return any(token_matches(g, self.token) for g in given if g is not None) or (
            token_matches(conn.cookies.get(COOKIE), self.cookie)
        )

    def _setting_cookie(self, send):
        """``send``, adding the session cookie to the response (a load with the right
        ``?token=``)."""
        header = f"{COOKIE}={self.cookie}; HttpOnly; Path=/; SameSite=Strict".encode()

        async def sending(message) -> None:
            if message["type"] == "http.response.start":
                message = {
                    **message,
                    "headers": [*message.get("headers", []), (b"set-cookie", header)],
                }
            await send(message)

        return sending


def _guarded(path: str) -> bool:
    return path.startswith(GUARDED) and path not in PUBLIC


async def _refuse(scope, receive, send, status: int, message: str) -> None:
    """A JSON refusal; a websocket handshake closed before it is accepted (HTTP 403)."""
    if scope["type"] == "websocket":
        await send({"type": "websocket.close", "code": WS_POLICY, "reason": message})
        return
    await JSONResponse({"detail": message}, status_code=status)(scope, receive, send)


async def _no_token(scope, receive, send) -> None:
    """401; a websocket accepted (with the first subprotocol it offers) and closed with 1008."""
    if scope["type"] == "http":
        return await JSONResponse({"detail": NO_TOKEN}, status_code=401)(scope, receive, send)
    await receive()  # websocket.connect
    offered = scope.get("subprotocols") or [None]
    await send({"type": "websocket.accept", "subprotocol": offered[0]})
    await send({"type": "websocket.close", "code": WS_POLICY, "reason": NO_TOKEN})
