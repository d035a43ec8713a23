"""Every error answer of the farm: one JSON shape, ``{"detail": [{"loc", "msg", "type"}]}``.

The routes raise :func:`bad`; the ASGI apps in front of the framework (farm/front.py,
farm/published.py, farm/security.py) answer with :func:`send` or write :func:`body` themselves;
:func:`install` makes FastAPI's own errors (validation, routing, 405) take the same shape.
"""

from __future__ import annotations

import json

from fastapi import FastAPI, HTTPException
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException


class ErrorDetail(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ErrorBody(BaseModel):
    """Every 4xx answer: what was wrong, and where (``loc`` names the field)."""

    detail: list[ErrorDetail]


#: The error answers every route may give, for the OpenAPI document.
ERRORS = {status: {"model": ErrorBody, "description": what} for status, what in (
    (400, "Bad request (a Host that is not allowed among them)"), (404, "Not found"),
    (403, "A page of an origin that is not allowed"), (413, "Body too large"),
    (422, "Validation error"), (429, "Too many requests: see Retry-After"),
    (503, "The store cannot record a change now (nothing changed)"))}


def detail(loc, msg: str, kind: str) -> list[dict]:
    """The ``detail`` list of one error; ``loc`` a list, or a dotted field name."""
    return [{"loc": loc.split(".") if isinstance(loc, str) else list(loc), "msg": msg,
             "type": kind}]


def body(loc, msg: str, kind: str) -> bytes:
    """The JSON body of one error."""
    return json.dumps({"detail": detail(loc, msg, kind)}).encode()


def bad(status: int, field: str, message: str, kind: str = "value_error"):
    """Raise the error answer ``status`` about ``field`` (dotted: "query.light")."""
    raise HTTPException(status, detail=detail(field, message, kind))


async def send(send_, status: int, loc, msg: str, kind: str, headers=()) -> None:
    """Answer an ASGI HTTP request with one error (``headers``: more (name, value) bytes)."""
    data = body(loc, msg, kind)
    await send_({"type": "http.response.start", "status": status,
                 "headers": [(b"content-type", b"application/json"),
                             (b"content-length", str(len(data)).encode()), *headers]})
    await send_({"type": "http.response.body", "body": data})


def allowed_methods(app, scope) -> list[str]:
    """The methods of every route whose path matches the request's (one path may have a
    route per method: GET and DELETE /failures)."""
    from starlette.routing import Match
    methods = set()
    for route in app.router.routes:
        if getattr(route, "methods", None) and route.matches(
                {**scope, "method": next(iter(route.methods))})[0] == Match.FULL:
            methods |= route.methods
    return sorted(methods)


def install(app: FastAPI) -> None:
    """FastAPI's, the router's and the parser's errors in the farm's shape."""

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request, exc: StarletteHTTPException):
        found = exc.detail if isinstance(exc.detail, list) else \
            detail([], str(exc.detail), "http_error")
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:  # every method of the path, not only its first route's
            headers["Allow"] = ", ".join(allowed_methods(app, request.scope))
        return JSONResponse({"detail": found}, status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def invalid(request, exc: RequestValidationError):
        # Pydantic's errors echo the input: a non-finite float (JSON's NaN, 1e400) would make
        # the answer itself invalid JSON. Keep loc, msg and type, never the input.
        found = [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")),
                  "type": str(e.get("type", "value_error"))} for e in exc.errors()]
        return JSONResponse({"detail": found}, status_code=422)
