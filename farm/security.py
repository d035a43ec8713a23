"""Who may do what on the farm: roles, hosts and origins, rate limits, connection timeouts.

- Roles. Visitors read: the scene, locate, maps, events, the viewer's files. Everything that
  writes (``PUT /api/v1/lights/...``, any non-GET API call) needs the operator's token as
  ``Authorization: Bearer TOKEN``, compared in constant time (hmac.compare_digest). A farm on
  loopback without a token lets local writes through (one user at a desk); one bound beyond
  loopback always has a token (``--token``, GIMAP_FARM_TOKEN, or generated and printed).
  Light changes are shared by every visitor, hence the token; a visitor without it still
  moves and recolours lights in their own view (direct light only; see the README).
- Hosts and origins. A request whose ``Host`` is not an allowed host is refused with 400
  (exact names, ``*.example.com`` or ``*``): a DNS-rebinding page cannot drive a farm on a visitor's
  loopback. A browser request from another origin (its ``Origin`` header, or ``Sec-Fetch-Site:
  cross-site`` without one) to the API or the WebSocket is refused with 403 unless its origin
  is allowed; allowed origins get CORS answers and preflights (Starlette's CORSMiddleware).
  Published maps (``/maps/``) stay readable from anywhere, like any static file.
- Rate limits. Per client address, token buckets: ``locate`` and ``around`` (one bucket) and writes; past them a 429 with
  Retry-After. (Behind a proxy every visitor has the proxy's address: raise the limits there.)
- Timeouts. A connection must send its request headers within ``header_timeout`` seconds and
  its body within ``body_timeout`` of them (:class:`GuardedHttpTools`); idle keep-alive
  connections close after uvicorn's ``timeout_keep_alive``.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import math
import re
import secrets
import time
from dataclasses import dataclass, field

from starlette.middleware.cors import CORSMiddleware
from starlette.routing import Match
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from . import errors

log = logging.getLogger("gimap.farm.security")

API = "/api/v1"
TOKEN_ENV = "GIMAP_FARM_TOKEN"
SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}
#: Client buckets remembered (oldest forgotten first): bounded memory under many clients.
MAX_CLIENTS = 10000


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the farm to this machine's one user at a desk: localhost,
    127.0.0.1 and ::1 only. Other loopback addresses (127.0.0.2, 127.1.2.3) are often given to
    containers or other users' services: treated as beyond loopback, so they get a token."""
    if host in ("localhost", ""):
        return True
    try:
        return ipaddress.ip_address(host) in (ipaddress.ip_address("127.0.0.1"),
                                              ipaddress.ip_address("::1"))
    except ValueError:
        return False


def default_hosts(bind: str) -> list[str]:
    """The bind address and this machine's loopback names (with any port)."""
    hosts = {"localhost", "127.0.0.1", "::1", "[::1]"}
    if bind not in ("0.0.0.0", "::"):
        hosts.add(bind)
    else:  # bound to every address: the operator must name the public one
        hosts.add("*")
    return sorted(hosts)


def new_token() -> str:
    return secrets.token_urlsafe(24)


@dataclass
class Bucket:
    tokens: float
    stamp: float


@dataclass
class RateLimit:
    """A token bucket per client: ``rate`` requests per second, bursts of ``burst``; rate 0
    means no limit."""

    rate: float
    burst: float
    clock: object = time.monotonic
    _buckets: dict = field(default_factory=dict)

    def retry_after(self, client: str) -> float:
        """0 when the request may go (and is counted), else seconds to wait."""
        if self.rate <= 0:
            return 0.0
        now = self.clock()
        b = self._buckets.pop(client, None) or Bucket(self.burst, now)
        b.tokens = min(self.burst, b.tokens + (now - b.stamp) * self.rate)
        b.stamp = now
        self._buckets[client] = b  # most recent last: the oldest is forgotten first
        if len(self._buckets) > MAX_CLIENTS:
            del self._buckets[next(iter(self._buckets))]
        if b.tokens >= 1.0:
            b.tokens -= 1.0
            return 0.0
        return (1.0 - b.tokens) / self.rate


@dataclass
class Policy:
    """What the farm allows. ``token`` None: writes need none (loopback only)."""

    token: str | None = None
    allowed_hosts: list = field(default_factory=lambda: default_hosts("127.0.0.1"))
    allowed_origins: list = field(default_factory=list)
    locate_rate: RateLimit = field(default_factory=lambda: RateLimit(50.0, 200.0))
    write_rate: RateLimit = field(default_factory=lambda: RateLimit(5.0, 20.0))


class FarmGuard:
    """ASGI middleware: allowed hosts, cross-site refusals, the operator's token for writes,
    rate limits, and CORS for allowed origins (Starlette's CORSMiddleware, only for requests
    that carry an Origin).

    One pass over the headers per request and nothing more for the common case (a published
    map or a locate from the farm's own page): it sits in front of every request. Runs on the
    event loop only (its buckets need no lock). Everything it refuses gets the farm's error
    body (detail: loc, msg, type); a refused WebSocket is closed before its handshake (the
    client sees 403).
    """

    def __init__(self, app, policy: Policy, routes=()):
        self.app, self.policy = app, policy
        self.origins = set(policy.allowed_origins)
        self.routes = list(routes)
        self.any_host = "*" in policy.allowed_hosts
        self.hosts = {h for h in policy.allowed_hosts if not h.startswith("*")}
        self.suffixes = tuple(h[1:] for h in policy.allowed_hosts if h.startswith("*."))
        self.cors = CORSMiddleware(app, allow_origins=list(policy.allowed_origins),
                                   allow_methods=["GET", "HEAD", "PUT"],
                                   allow_headers=["Authorization", "Content-Type"],
                                   expose_headers=["X-Gimap-Centre"], max_age=600)

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        host = origin = site = auth = None
        for k, v in scope.get("headers", ()):
            if k == b"host":
                host = v
            elif k == b"origin":
                origin = v
            elif k == b"sec-fetch-site":
                site = v
            elif k == b"authorization":
                auth = v
        if not self._host_allowed(host):
            return await self._refuse(scope, send, 400, "header.host", "this host name is not "
                                      "served here (--allowed-hosts)", "invalid_host", [])
        if scope["path"].startswith(API):
            refusal = self._refusal(scope, host, origin, site, auth)
            if refusal is not None:
                return await self._refuse(scope, send, *refusal)
        if origin is not None and scope["type"] == "http":
            return await self.cors(scope, receive, send)
        await self.app(scope, receive, send)

    def _host_allowed(self, header: bytes | None) -> bool:
        if self.any_host:
            return True
        if not header:
            return False
        host = header.decode("latin-1").lower()
        host = host[:host.index("]") + 1] if host.startswith("[") and "]" in host \
            else host.rsplit(":", 1)[0] if host.count(":") == 1 else host
        return host in self.hosts or (bool(self.suffixes) and host.endswith(self.suffixes))

    def _writes(self, scope) -> bool:
        """Whether an unsafe request reaches a route that takes it (else the app answers
        404 or 405 as for anyone)."""
        return not self.routes or any(r.matches(scope)[0] == Match.FULL for r in self.routes)

    def _refusal(self, scope, host, origin, site, auth):
        if origin is not None:
            name = origin.decode("latin-1")
            if name not in self.origins and name != self._own(scope, host):
                return (403, "header.origin", f"origin {name} is not allowed "
                        "(--allowed-origins)", "forbidden_origin", [])
        elif site == b"cross-site":
            return (403, "header.origin", "a cross-site request without an allowed origin",
                    "forbidden_origin", [])
        client = (scope.get("client") or ("?", 0))[0]
        if scope["type"] == "http" and scope["method"] not in SAFE_METHODS \
                and self._writes(scope):
            if self.policy.token is not None and not self._authorised(auth):
                return (401, "header.authorization", "changing the farm needs the operator's "
                        "token (Authorization: Bearer TOKEN)", "unauthorized",
                        [(b"www-authenticate", b'Bearer realm="gimap"')])
            wait = self.policy.write_rate.retry_after(client)
        elif scope["path"] in (f"{API}/locate", f"{API}/around"):
            # A batch of the cells around a camera is one request of the bucket (its maps,
            # fetched next, are static files that no bucket limits).
            wait = self.policy.locate_rate.retry_after(client)
        else:
            wait = 0.0
        if wait > 0:
            return (429, "client", f"too many requests from {client}; retry in {wait:.1f} s",
                    "rate_limited", [(b"retry-after", str(max(1, math.ceil(wait))).encode())])
        return None

    def _authorised(self, header: bytes | None) -> bool:
        scheme, _, given = (header or b"").decode("latin-1").partition(" ")
        return scheme.lower() == "bearer" and hmac.compare_digest(
            given.strip().encode(), self.policy.token.encode())

    @staticmethod
    def _own(scope, host: bytes | None) -> str | None:
        """The farm's own origin as the browser names it (same-origin requests send it too)."""
        if not host:
            return None
        scheme = {"ws": "http", "wss": "https"}.get(scope.get("scheme"), scope.get("scheme"))
        return f"{scheme}://{host.decode('latin-1')}"

    @staticmethod
    async def _refuse(scope, send, status, field_, message, kind, extra):
        if scope["type"] == "websocket":
            return await send({"type": "websocket.close", "code": 1008})
        await errors.send(send, status, [field_], message, kind, extra)


def guard(app, policy: Policy, routes=()):
    """The farm's app behind its guard. ``routes``: the API's, to tell a write from a method
    no route takes."""
    return FarmGuard(app, policy, routes)


#: A request's line and headers, in all (uvicorn has no cap: a 16 MB header was answered 200).
MAX_HEADER_BYTES = 64 * 1024
_HOST = re.compile(rb"^(?:[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                   rb"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*\.?"
                   rb"|\[[0-9A-Fa-f:.]+\])(?::[0-9]{1,5})?$")


class _Refused(Exception):
    """Raised in a parser callback once the request has been answered: the parser stops, and
    uvicorn's answer to a parser error (send_400_response) sees ours went out."""


class GuardedHttpTools(HttpToolsProtocol):
    """uvicorn's httptools protocol with a deadline for a request's headers and for its body
    (uvicorn has none: a client sending a byte a minute held a connection for good), a cap on
    the headers' size (431), and one well-formed Host header per request (else 400)."""

    header_timeout = 10.0
    body_timeout = 30.0

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._deadline = None
        self._header_bytes = 0  # of the request whose headers are coming (None: none is)
        self._answered = False
        self._arm(self.header_timeout)

    def data_received(self, data: bytes) -> None:
        # Counted as they arrive, before the parser buffers them: a huge header never fills
        # memory. (A body arriving in the same packet counts too: a request with small headers
        # and its 16 KiB body is still far below the cap.)
        if self._header_bytes is not None and not self._answered:
            self._header_bytes += len(data)
            if self._header_bytes > MAX_HEADER_BYTES:
                self._answer(431, "Request Header Fields Too Large", ["header"],
                             f"request line and headers over {MAX_HEADER_BYTES} bytes",
                             "too_large")
        if not self._answered:
            super().data_received(data)

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._header_bytes = 0
        self._arm(self.header_timeout)

    def _answer(self, status: int, reason: str, loc: list, msg: str, kind: str) -> None:
        """Answer with a JSON error and close the connection."""
        body = errors.body(loc, msg, kind)
        self.transport.write(
            f"HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\n"
            f"content-length: {len(body)}\r\nconnection: close\r\n\r\n".encode() + body)
        self._answered = True
        self._disarm()
        self.transport.close()

    def _refuse(self, *answer) -> None:
        """Inside a parser callback: answer, and stop parsing."""
        self._answer(*answer)
        raise _Refused()

    def send_400_response(self, msg: str) -> None:
        if not self._answered:  # uvicorn's answer to a parser error, unless ours went out
            super().send_400_response(msg)

    def on_headers_complete(self) -> None:
        hosts = [v for n, v in self.headers if n == b"host"]
        if len(hosts) > 1 or (hosts and not _HOST.match(hosts[0])):
            self._refuse(400, "Bad Request", ["header", "host"],
                         "one Host header, a host name or address with an optional port",
                         "value_error")
        self._header_bytes = None
        super().on_headers_complete()
        if self.parser.should_upgrade():  # a WebSocket: its own protocol takes the transport
            self._disarm()
        else:
            self._arm(self.body_timeout)

    def on_message_complete(self) -> None:
        super().on_message_complete()
        self._disarm()

    def connection_lost(self, exc) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _arm(self, seconds: float) -> None:
        self._disarm()
        self._deadline = self.loop.call_later(seconds, self._expire)

    def _disarm(self) -> None:
        if getattr(self, "_deadline", None) is not None:
            self._deadline.cancel()
            self._deadline = None

    def _expire(self) -> None:
        self._deadline = None
        if not self.transport.is_closing():
            log.warning("closed a connection from %s: request not received in time",
                        self.client[0] if self.client else "?")
            self.transport.close()
