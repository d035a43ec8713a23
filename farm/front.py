"""The ASGI apps in front of the framework: the body limit, and plain locates answered at once.

The order of the whole stack (farm/app.py composes it): the guard (farm/security.py), published
maps (farm/published.py), :class:`FastLocate`, :class:`BodyLimit`, then FastAPI's routes.
"""

from __future__ import annotations

import re

from . import errors
from .answers import API, locate_body
from .maptree import UnknownLight

#: The largest request body (a light change is a few hundred bytes).
MAX_BODY_BYTES = 16 * 1024
LOCATE = f"{API}/locate"


def client_of(scope) -> str | None:
    """The client's address, who the tasks its requests queue count against (behind a proxy,
    the proxy's: as for the rate limits)."""
    client = scope.get("client")
    return client[0] if client else None


class BodyLimit:
    """ASGI middleware: 413 for a request body over ``limit`` bytes, declared or streamed."""

    def __init__(self, app, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.limit):
            return await _too_large(send, self.limit)
        seen, answered = 0, False

        async def limited():
            # A streamed (chunked) body past the limit: answered here, and the app is told the
            # client went (an exception raised into it would become its own 400 or 500).
            nonlocal seen, answered
            if answered:
                return {"type": "http.disconnect"}
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:
                answered = True
                await _too_large(send, self.limit)
                return {"type": "http.disconnect"}
            return message

        async def unless_answered(message):
            if not answered:
                await send(message)

        try:
            await self.app(scope, limited, unless_answered)
        except Exception:
            if not answered:
                raise  # the app's own error; after our 413 its complaint about the body is moot


async def _too_large(send, limit):
    await errors.send(send, 413, ["body"], f"body over {limit} bytes", "too_large")


_NUMBER = re.compile(rb"^-?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]{1,3})?$")
_LIGHT_KEY = re.compile(rb"^[0-9a-f]{16}$")


class FastLocate:
    """ASGI middleware: ``GET /api/v1/locate`` answered before the framework.

    Only a plain, valid query (x, y, z as decimal numbers inside the bounds, an optional light
    key) is answered here, by the same MapTree call and JSON as the route (a hot leaf's
    answer encoded once); anything else (a bad value, an extra or repeated parameter) goes to
    the FastAPI route, which validates and answers as documented. The framework's routing
    and validation cost more than the answer itself (tests/bench/results/farm.md).
    """

    def __init__(self, app, farm):
        self.app, self.farm = app, farm
        tree = farm.maptree.tree
        self.lo, self.hi = tree.min, tree.min + tree.size

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["path"] == LOCATE \
                and scope["method"] == "GET":
            body = self._answer(scope["query_string"], client_of(scope))
            if body is not None:
                await send({"type": "http.response.start", "status": 200,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)

    def _answer(self, query: bytes, client: str | None) -> bytes | None:
        params = {}
        for part in query.split(b"&"):
            name, eq, value = part.partition(b"=")
            if not eq or name in params:
                return None
            params[name] = value
        light = params.pop(b"light", None)
        if set(params) != {b"x", b"y", b"z"} or (light is not None and not
                                                 _LIGHT_KEY.match(light)):
            return None
        p = []
        for axis, name in enumerate((b"x", b"y", b"z")):
            if not _NUMBER.match(params[name]):
                return None
            v = float(params[name])
            if not (self.lo[axis] <= v <= self.hi[axis]):
                return None
            p.append(v)
        try:
            answer = self.farm.maptree.locate(p, light.decode() if light else None, client)
            return locate_body(answer)
        except (ValueError, UnknownLight):
            return None  # the route says why
