"""The farm's HTTP API (FastAPI): manifest, locate, node maps, lights, events, stats, viewer files.

Routes are versioned under ``/api/v1`` and described by the OpenAPI document at
``/api/v1/openapi.json``. Positions are Blender world coordinates (Z up, metres); the manifest
gives the matrix to three.js space. Every bad input is a 4xx with a JSON body naming the field;
no request string ever becomes a path (node keys and light keys are validated first).
Published maps (farm/published.py) are served at ``/maps/`` in front of the API.

Concurrency: async routes only read in-memory state (farm/maptree.py says how); anything that
touches the disk runs on a worker thread or the writer thread (farm/writer.py), the store's only
writer. See farm/maptree.py for the locking rules.
"""


import asyncio
import contextlib
import json
import logging
import math
import re
import sqlite3
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import Annotated, Literal

from fastapi import Depends, FastAPI, HTTPException, Path as PathParam, Query, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.security import HTTPBearer
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.websockets import WebSocketDisconnect

from addon.core import octree as oct
from addon.core import render_task as rt, tempdirs
from addon.core.exr import read_cube_exr
from addon.core.settings import BakeSettings
from addon.core import view_lut
from addon.core.store import GLTF_NAME, VIEW_NAME, WORLD_NAME, Store, StoreError
from addon.core.tolerances import LIGHT_CHANGE_TOLERANCE

from . import encoding as enc
from . import published
from .backends import LocalBackend, RayBackend, SceneFile
from .maptree import Answer, MapTree, UnknownLight
from .metrics import metrics_text
from .workers import Supervisor
from .writer import Writer

log = logging.getLogger("gimap.farm")

API = "/api/v1"
VIEWER_DIST = Path(__file__).resolve().parents[1] / "viewer" / "dist"
MAX_BODY_BYTES = 16 * 1024
MAX_KEY = (1 << (3 * oct.MAX_LEVEL + 1)) - 1
LIGHT_KEY_PATTERN = r"^[0-9a-f]{16}$"
VERSION_PATTERN = r"^[0-9a-f]{1,32}$"
#: Lights may move at most this many scene diagonals outside the bounds.
LIGHT_REACH = 2.0
MAX_ENERGY = 1e7
#: Event messages a WebSocket subscriber may fall behind by before events are dropped for it.
EVENT_BACKLOG = 1024
#: How long an operator's change (a light, the blocklist) waits for the store to record it,
#: behind the writer's queue.
STORE_WAIT_SECONDS = 30.0


def light_update_model(tree) -> type[BaseModel]:
    """The body of ``PUT /lights/{name}`` for this scene: new parameters of one dynamic light;
    fields left out keep their values. The location's bounds (the scene's box, widened by
    LIGHT_REACH diagonals) are in the schema, so a client knows them before it asks."""
    lo, hi = tree.min, tree.min + tree.size
    reach = LIGHT_REACH * max(float(math.dist(lo, hi)), 1e-9)
    # Strict: JSON types as the schema says them (no "1.0" for a number, no 0 for false).
    axes = tuple(Annotated[float, Field(strict=True, allow_inf_nan=False, ge=float(a - reach),
                                        le=float(b + reach))] for a, b in zip(lo, hi))
    unit = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=1)]
    angle = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-100, le=100)]
    from pydantic import create_model
    return create_model(
        "LightUpdate", __config__=ConfigDict(extra="forbid"),
        location=(tuple[axes] | None, Field(None, description="Blender world position, metres")),
        rotation=(tuple[angle, angle, angle] | None, Field(None, description="Euler XYZ, radians")),
        color=(tuple[unit, unit, unit] | None, Field(None, description="linear RGB, 0..1")),
        energy=(float | None, Field(None, strict=True, ge=0, le=MAX_ENERGY, allow_inf_nan=False,
                                    description="Watts (Blender units)")),
        on=(bool | None, Field(None, strict=True)))


class ErrorDetail(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ErrorBody(BaseModel):
    """Every 4xx answer: what was wrong, and where (``loc`` names the field)."""

    detail: list[ErrorDetail]


ERRORS = {status: {"model": ErrorBody, "description": what} for status, what in (
    (400, "Bad request (a Host that is not allowed among them)"), (404, "Not found"),
    (403, "A page of an origin that is not allowed"), (413, "Body too large"),
    (422, "Validation error"), (429, "Too many requests: see Retry-After"),
    (503, "The store cannot record a change now (nothing changed)"))}
#: The operator's token (farm/security.py checks it; declared here for the API's users).
OPERATOR = HTTPBearer(auto_error=False, scheme_name="operator token",
                      description="the operator's token: `--token` or GIMAP_FARM_TOKEN")


class EventHub:
    """Fan-out of JSON events to WebSocket subscribers; publish() is safe from any thread.

    A subscriber that falls EVENT_BACKLOG events behind loses the newer ones; each drop is
    counted and logged (the viewer re-locates on its next move, so nothing stays lost)."""

    def __init__(self):
        self.loop: asyncio.AbstractEventLoop | None = None
        self.queues: set[asyncio.Queue] = set()
        self.dropped = 0

    def publish(self, event: dict) -> None:
        if self.loop is None:
            return
        for q in list(self.queues):
            self.loop.call_soon_threadsafe(self._offer, q, event)

    def _offer(self, q: asyncio.Queue, event: dict) -> None:
        try:
            q.put_nowait(event)
        except asyncio.QueueFull:
            self.dropped += 1
            log.warning("dropped a %s event for a subscriber %d events behind (%d dropped in "
                        "all)", event.get("type"), q.qsize(), self.dropped)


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
    body = json.dumps({"detail": [{"loc": ["body"], "msg": f"body over {limit} bytes",
                                   "type": "too_large"}]}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json")]})
    await send({"type": "http.response.body", "body": body})



class Farm:
    """Everything the API serves from: the map tree, the writer, the workers and the events.

    backend : "local" (spawned processes) or "ray" (actors; ``ray_address`` None starts Ray on
        this machine, "auto" or "HOST:PORT" joins a cluster; ``gpus_per_worker`` is each
        actor's num_gpus)
    """

    def __init__(self, store_root, blend=None, workers: int = 1, heat_capacity=None,
                 task_timeout: float = 300.0, max_renders: int = 50,
                 memory_limit_mb: float = 4096.0, heat_flush_seconds: float = 10.0,
                 split_tolerance: float | None = None,
                 light_change_tolerance: float | None = LIGHT_CHANGE_TOLERANCE,
                 progressive: bool = True, backend: str = "local",
                 ray_address: str | None = None, gpus_per_worker: float = 0,
                 max_light_states: int = 32, device: str = "auto"):
        self.root = Path(store_root)
        with Store(self.root) as store:
            try:
                self.meta = store.meta
                self.resolution = store.resolution
                self.maptree = MapTree(store, heat_capacity=heat_capacity)
                settings = self.meta.get("bake_settings") or {"resolution": self.resolution}
                self.settings = BakeSettings(**settings)
            except (KeyError, TypeError, ValueError) as err:  # SettingsError is a ValueError
                raise StoreError(f"the store at {self.root} has damaged metadata "
                                 f"({type(err).__name__}: {err})") from None
        if split_tolerance is not None:  # else the store's (an adaptive bake sets it)
            self.maptree.split_tolerance = split_tolerance or None
        self.events = EventHub()
        #: One light change at a time, from the answer's state to its event (change_light).
        self._light_lock = threading.Lock()
        #: The last light change made: what a viewer that (re)connects is told first.
        self.light_announced = {"seq": 0, "light_key": self.maptree.light_key,
                                "lights": self.maptree.lights}
        recorded = self.meta.get("blend_path")
        blend = blend or recorded
        self.blend = Path(blend) if blend and Path(blend).is_file() else None
        #: Why this farm renders nothing (None when it renders): said loudly at start and by
        #: /api/v1/workers.
        self.not_rendering = (
            "--workers 0" if workers <= 0 else None if self.blend is not None else
            "the store records no scene file (give --blend)" if not recorded else
            f"the scene file the store was baked from, {recorded}, is gone (give --blend)")
        self.writer = Writer(self.root, self.maptree, on_stored=self._on_stored,
                             max_light_states=max_light_states)
        self.backend_name = backend
        self._backend_args = dict(max_renders=max_renders, memory_limit_mb=memory_limit_mb,
                                  ray_address=ray_address, gpus_per_worker=gpus_per_worker,
                                  device=device)
        self.supervisor = None
        self.scene = None
        self._backend = None
        self._supervisor_args = dict(n_workers=workers, settings_json=self.settings.to_json(),
                                     task_timeout=task_timeout,
                                     change_tolerance=light_change_tolerance or None,
                                     progressive=progressive)
        self.rendering = self.blend is not None and workers > 0
        self.heat_flush_seconds = heat_flush_seconds
        self._flusher = None
        self._stop = threading.Event()
        self.bytes_served = 0
        self._world_png: bytes | None = None  # world_png's encoding, made on first request
        self.started = time.time()

    def _make_backend(self):
        self.scene = SceneFile.of(self.blend)
        a = self._backend_args
        if self.backend_name == "ray":
            return RayBackend(self.scene, address=a["ray_address"],
                              gpus_per_worker=a["gpus_per_worker"], max_renders=a["max_renders"],
                              memory_limit_mb=a["memory_limit_mb"], device=a["device"])
        return LocalBackend(self.scene, max_renders=a["max_renders"],
                            memory_limit_mb=a["memory_limit_mb"], device=a["device"])

    def connect(self) -> None:
        """Prepare the render backend (start or join Ray): before serving, so that a cluster
        that cannot be reached is one clear error, not a failed startup."""
        if self.rendering and self._backend is None:
            self._backend = self._make_backend()

    def start(self) -> None:
        tempdirs.clean_stale()  # what killed workers and bakes of earlier runs left behind
        if self.rendering:
            self.connect()
            self.supervisor = Supervisor(self.maptree, self.writer, self._backend,
                                         self.scene.hash, **self._supervisor_args)
            self.supervisor.start()
        self._flusher = threading.Thread(target=self._flush_loop, daemon=True, name="gimap-heat")
        self._flusher.start()

    def stop(self) -> None:
        self._stop.set()
        if self.supervisor:
            self.supervisor.stop()
        if self._flusher:
            self._flusher.join(5)
        self.flush_heat()
        self.writer.close()

    def world_png(self) -> bytes | None:
        """The world cube (WORLD_NAME, written by the bake) in rgbe8, encoded once."""
        if self._world_png is None:
            path = self.root / WORLD_NAME
            if not path.is_file():
                return None
            self._world_png = enc.encode(read_cube_exr(path), "rgbe8")
        return self._world_png

    def flush_heat(self) -> int:
        """Write the heat of visited leaves and the queued marks of new tasks to the store."""
        self.writer.mark_queued(self.maptree.take_queued_marks())
        return self.writer.persist_heat(self.maptree.take_heat_updates()).result()

    def _flush_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(0.05):  # batched visits fold in 20 times a second
            self.maptree.fold_visits()
            if time.monotonic() - last >= self.heat_flush_seconds:
                last = time.monotonic()
                try:
                    self.flush_heat()
                except Exception:
                    log.exception("could not write heat to the store")

    def change_light(self, name: str, changes: dict) -> dict:
        """Change one dynamic light for every visitor; returns the light_changed event.

        One change at a time: the new state is recorded in the store first (when that fails,
        nothing changed: memory, events and renders keep the old state), then made current,
        then announced with a sequence number, so viewers get changes in the order they were
        made and each answer's key and lights are one state. KeyError for no such light;
        OSError, sqlite3.Error or TimeoutError when the store cannot record it.
        """
        with self._light_lock:
            key, lights = self.maptree.changed_lights(name, changes)
            self.writer.persist_light(key, lights).result(STORE_WAIT_SECONDS)
            self.maptree.set_lights(lights)
            event = {"type": "light_changed", "seq": self.light_announced["seq"] + 1,
                     "light_key": key, "lights": lights}
            self.light_announced = {k: event[k] for k in ("seq", "light_key", "lights")}
            self.events.publish(event)
        try:  # made and announced; the cap's deletions are the store's housekeeping
            self.writer.cap_light_states().result(STORE_WAIT_SECONDS)
        except Exception:
            log.exception("could not delete the light states past the cap")
        return event

    def clear_failures(self, key: int | None = None) -> list[tuple[int, str]]:
        """Clear the blocklist (of node ``key``, or all of it), in memory and in the store;
        the pairs cleared."""
        pairs = self.maptree.clear_failures(key)
        self.writer.clear_failures(pairs).result(STORE_WAIT_SECONDS)
        return pairs

    def _on_stored(self, result: rt.RenderResult, version: str | None) -> None:
        if result.outcome not in (rt.BAKED, rt.CARRIED_OVER):
            return
        key, light = result.key, result.light_key
        self.events.publish({"type": "node_ready", "key": key, "level": oct.key_level(key),
                             "light_key": light, "url": map_url(key, light, version),
                             "quality": result.quality})

    async def publish(self, key: int, light: str, version: str | None = None) -> str | None:
        """Publish (key, light)'s maps if they are not yet (a store baked by the CLI); their
        version, or None when the node has no maps for the light key (or not ``version``)."""
        if not self.maptree.has_maps(key, light) or \
                (version is not None and self.maptree.version(key, light) != version):
            return None  # nothing to publish: never a writer job for a stranger's URL
        return await asyncio.wrap_future(self.writer.publish(key, light))


def map_url(key: int, light: str, version: str | None, encoding: str = enc.DEFAULT_ENCODING):
    """URL of a node's maps: the published, immutable file when the version is known."""
    if version:
        return published.url(light, key, version, encoding)
    return f"{API}/nodes/{key}/maps?light={light}&encoding={encoding}"


def _served_json(served) -> dict | None:
    if served is None:
        return None
    return {**asdict(served), "url": map_url(served.key, served.light_key, served.version)}


def around_json(answer: Answer, level: int, cells: dict) -> dict:
    """The body of an around answer: the locate answer, the level and the cells' nodes."""
    nodes, index = [], {}
    for served in cells.values():
        if served is not None and served not in index:
            index[served] = len(nodes)
            nodes.append(_served_json(served))
    return {**_answer_json(answer), "level": level, "nodes": nodes,
            "cells": [[cell, index[s] if s is not None else -1] for cell, s in cells.items()]}


def _answer_json(answer: Answer) -> dict:
    served = _served_json(answer.served)
    return {"leaf": answer.leaf, "light_key": answer.light_key, "served": served,
            "is_leaf": answer.is_leaf, "pending": answer.pending,
            "from_heat_table": answer.from_heat_table, "blocked": answer.blocked}


DOCS_ASSETS = f"{API}/docs-assets"


def _offline_docs(app: FastAPI) -> None:
    """Swagger UI at /api/v1/docs from the fastapi-offline package's files: no CDN, and no
    validator badge (Swagger UI would ask validator.swagger.io), so it works offline."""
    import fastapi_offline
    from fastapi.openapi.docs import get_swagger_ui_html
    assets = Path(fastapi_offline.__file__).parent / "static"
    app.mount(DOCS_ASSETS, StaticFiles(directory=assets), name="docs-assets")

    @app.get(f"{API}/docs", include_in_schema=False)
    def docs():
        return get_swagger_ui_html(openapi_url=app.openapi_url, title=f"{app.title}: API",
                                   swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
                                   swagger_favicon_url=f"{DOCS_ASSETS}/favicon.png",
                                   swagger_ui_parameters={"validatorUrl": None})


def locate_response(farm: Farm, answer: Answer) -> bytes:
    """The JSON body of a locate answer; a hot leaf's is encoded once per answer."""
    if answer.from_heat_table:
        hot = farm.maptree.heat_table.peek(answer.leaf, answer.light_key)
        if hot is not None and hot.answer is answer:
            if hot.response is None:
                hot.response = json.dumps(_answer_json(answer)).encode()
            return hot.response
    return json.dumps(_answer_json(answer)).encode()


def _bad(status: int, field: str, message: str, kind: str = "value_error"):
    raise HTTPException(status, detail=[{"loc": field.split("."), "msg": message,
                                         "type": kind}])


def _operation_ids_per_method(app: FastAPI) -> None:
    """One operationId per operation: FastAPI names a GET-and-HEAD route's operations after
    one of its methods, the same id twice (and warns). Each gets its own method's name."""
    import warnings
    make = app.openapi

    def openapi():
        if app.openapi_schema is None:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Duplicate Operation ID")
                schema = make()
            for ops in schema["paths"].values():
                for method, op in ops.items():
                    if isinstance(op, dict) and "operationId" in op:
                        stem = re.sub(r"_(get|head|put|post|delete|patch|options)$", "",
                                      op["operationId"])
                        op["operationId"] = f"{stem}_{method}"
            app.openapi_schema = schema
        return app.openapi_schema
    app.openapi = openapi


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


def create_app(farm: Farm, token_required: bool = False) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app):
        farm.events.loop = asyncio.get_running_loop()
        await asyncio.to_thread(farm.start)
        try:
            yield
        finally:
            await asyncio.to_thread(farm.stop)

    app = FastAPI(title="GI Map Tree farm", version="1", lifespan=lifespan,
                  openapi_url=f"{API}/openapi.json", docs_url=None, redoc_url=None,
                  responses=ERRORS)
    _offline_docs(app)
    _operation_ids_per_method(app)
    app.add_middleware(BodyLimit, limit=MAX_BODY_BYTES)
    tree = farm.maptree.tree
    lo, hi = tree.min, tree.min + tree.size
    LightUpdate = light_update_model(tree)
    light_names = sorted(farm.maptree.lights) or ["light"]

    def axis(i: int, name: str):
        return Annotated[float, Query(allow_inf_nan=False, ge=float(lo[i]), le=float(hi[i]),
                                      description=f"Blender world {name}, inside the bounds")]

    @app.api_route(f"{API}/scene", methods=["GET", "HEAD"], tags=["viewer"],
                   summary="Scene manifest")
    def scene():
        meta = farm.meta
        return {"scene": meta.get("scene"), "bounds": {"min": list(tree.bounds_min),
                                                       "max": list(tree.bounds_max)},
                "depth": tree.depth, "resolution": farm.resolution,
                "three_matrix": meta.get("three_matrix"), "light_key": farm.maptree.light_key,
                "lights": farm.maptree.lights, "static_lights": meta.get("static_lights", {}),
                "pixel_filter": meta.get("pixel_filter"),
                "gltf_url": "/scene.glb",
                "world_url": "/world.png" if (farm.root / WORLD_NAME).is_file() else None,
                "view": ({"url": "/view.png", "size": view_lut.SIZE,
                          "stops": [view_lut.LO, view_lut.HI]}
                         if (farm.root / VIEW_NAME).is_file() else None),
                "encodings": sorted(enc.ENCODINGS), "default_encoding": enc.DEFAULT_ENCODING,
                "rendering": farm.rendering, "not_rendering": farm.not_rendering,
                "backend": farm.backend_name}

    @app.get(f"{API}/locate", tags=["viewer"], summary="Node to use at a position")
    async def locate(x: axis(0, "x"), y: axis(1, "y"), z: axis(2, "z"),
                     light: Annotated[str | None, Query(pattern=LIGHT_KEY_PATTERN)] = None):
        try:
            answer = farm.maptree.locate((x, y, z), light)
        except UnknownLight as err:
            _bad(404, "query.light", err.args[0], "not_found")
        except ValueError as err:
            _bad(422, "query.x", str(err))
        return Response(locate_response(farm, answer), media_type="application/json")

    @app.get(f"{API}/around", tags=["viewer"],
             summary="The camera's node and the nodes serving the cells around it")
    async def around(x: axis(0, "x"), y: axis(1, "y"), z: axis(2, "z"),
                     light: Annotated[str | None, Query(pattern=LIGHT_KEY_PATTERN)] = None,
                     level: Annotated[int | None, Query(ge=0, le=tree.depth, description=(
                         "level L of the lattice the viewer blends (default: the level of "
                         "the node serving the camera)"))] = None):
        """One batch for the blended warp (DESIGN.md, "Farm request flow", step 1): the
        locate answer for the camera (one visit), plus ``cells``: [cell key, index into
        ``nodes`` or -1] for the level-L cells within 1.5 cell diagonals of the camera and the
        coarser rings around them (addon/core/neighbourhood.py), and ``nodes``: the served
        nodes, as in a locate answer. Neighbours are not visits; missing nodes are queued."""
        try:
            answer, lv, cells = farm.maptree.around((x, y, z), light, level)
        except UnknownLight as err:
            _bad(404, "query.light", err.args[0], "not_found")
        except ValueError as err:
            _bad(422, "query.x", str(err))
        return Response(json.dumps(around_json(answer, lv, cells)).encode(),
                        media_type="application/json")

    @app.get(f"{API}/nodes/{{key}}/maps", tags=["viewer"], summary="A node's encoded maps",
             responses={200: {"content": {"image/png": {}, "image/x-exr": {}}},
                        304: {"description": "Not modified"}})
    async def node_maps(request: Request, key: Annotated[int, PathParam(ge=1, le=MAX_KEY)],
                        light: Annotated[str, Query(pattern=LIGHT_KEY_PATTERN)],
                        encoding: Literal["rgbe8", "exr-half"] = enc.DEFAULT_ENCODING,
                        v: Annotated[str | None, Query(pattern=VERSION_PATTERN)] = None):
        try:
            level = oct.key_level(key)
        except ValueError as err:  # a well-formed integer that names no node
            _bad(404, "path.key", str(err), "not_found")
        if level > tree.depth:
            _bad(404, "path.key", f"node {key} is below the tree's depth {tree.depth}",
                 "not_found")
        version = farm.maptree.version(key, light)
        if not farm.maptree.has_maps(key, light) or version is None:
            _bad(404, "path.key", f"node {key} has no maps for light key {light}", "not_found")
        etag = f'"{light}-{key}-{version}-{published.EXTENSIONS[encoding]}"'
        # Immutable only under the versioned URL: a preview is replaced by the final maps.
        cache = "public, max-age=31536000, immutable" if v == version else "no-cache"
        centre = ",".join(f"{c:.9g}" for c in farm.maptree.centre(key))
        headers = {"ETag": etag, "Cache-Control": cache, "X-Gimap-Centre": centre,
                   "Access-Control-Expose-Headers": "X-Gimap-Centre"}
        if request.headers.get("if-none-match") == etag:
            return Response(status_code=304, headers=headers)
        data = await app.state.published.fetch(
            published.relpath(light, key, version, encoding), key, light, version)
        if data is None:
            _bad(404, "path.key", f"node {key}'s maps were replaced; ask again", "not_found")
        farm.bytes_served += len(data)
        return Response(data, media_type=enc.ENCODINGS[encoding], headers=headers)

    @app.api_route(f"{API}/lights", methods=["GET", "HEAD"], tags=["lights"],
                   summary="Dynamic lights and the light key")
    def get_lights():
        return {"light_key": farm.maptree.light_key, "lights": farm.maptree.lights}

    # The token is declared where the farm has one (a loopback farm without one lets writes
    # through); farm/security.py checks it either way.
    secured = {"dependencies": [Depends(OPERATOR)],
               "responses": {401: {"model": ErrorBody,
                                   "description": "The operator's token is needed"}}} \
        if token_required else {}

    @app.put(f"{API}/lights/{{name}}", tags=["lights"], summary="Change a dynamic light",
             **secured)
    def put_light(name: Annotated[str, PathParam(max_length=64, examples=light_names)],
                  update: LightUpdate):
        """Shared by every visitor: the farm re-renders GI for the new light state."""
        changes = {k: list(v) if isinstance(v, tuple) else v
                   for k, v in update.model_dump(exclude_none=True).items()}
        try:
            event = farm.change_light(name, changes)
        except KeyError:
            _bad(404, "path.name", f"no dynamic light named {name!r}", "not_found")
        except (OSError, sqlite3.Error, StoreError, TimeoutError) as err:
            log.error("light change of %s not made: the store cannot record it: %s", name, err)
            _bad(503, "path.name", f"the store cannot record the light change ({err}); "
                 "nothing changed", "service_unavailable")
        return {k: event[k] for k in ("seq", "light_key", "lights")}

    @app.delete(f"{API}/failures", tags=["operator"], summary="Clear the blocklist",
                **secured)
    def clear_failures():
        """Forget every recorded failure: blocklisted nodes are rendered again when asked
        for (after the cause, a bad material, a missing texture, is fixed)."""
        return {"cleared": [{"key": k, "light_key": lk} for k, lk in farm.clear_failures()]}

    @app.delete(f"{API}/failures/{{key}}", tags=["operator"],
                summary="Clear one node's failures", **secured)
    def clear_node_failures(key: Annotated[int, PathParam(ge=1, le=MAX_KEY)]):
        """Forget the failures recorded for one node, for every light key."""
        return {"cleared": [{"key": k, "light_key": lk} for k, lk in farm.clear_failures(key)]}

    @app.get(f"{API}/failures", tags=["operator"], summary="Blocklisted nodes")
    def failures():
        """Nodes whose renders failed too often for a light key: never queued again for it."""
        return {"blocked": [{"key": k, "light_key": lk, "attempts": n}
                            for k, lk, n in farm.maptree.blocklist()]}

    @app.get(f"{API}/workers", tags=["operator"], summary="Render workers")
    def workers():
        """The live render workers (slot, pid, Ray node, device) of the backend."""
        sup = farm.supervisor
        return {"backend": farm.backend_name, "workers": sup.describe() if sup else [],
                "not_rendering": farm.not_rendering or (sup.cannot_start if sup else None)}

    @app.get(f"{API}/stats", tags=["operator"], summary="Prometheus metrics",
             responses={200: {"content": {"text/plain": {}}}})
    def stats():
        body, media_type = metrics_text(farm)
        return Response(body, media_type=media_type)

    @app.websocket(f"{API}/events")
    async def events(ws: WebSocket):
        await ws.accept()
        q: asyncio.Queue = asyncio.Queue(maxsize=EVENT_BACKLOG)
        farm.events.queues.add(q)
        try:
            await ws.send_json({"type": "hello", **farm.light_announced})
            while True:
                await ws.send_json(await q.get())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            farm.events.queues.discard(q)

    @app.api_route("/scene.glb", methods=["GET", "HEAD"], tags=["viewer"],
                   summary="The scene as glTF binary", response_class=FileResponse,
                   responses={200: {"content": {"model/gltf-binary": {}}}})
    def gltf():
        path = farm.root / GLTF_NAME
        if not path.is_file():
            _bad(404, "path", "this store has no scene.glb", "not_found")
        return FileResponse(path, media_type="model/gltf-binary")

    @app.api_route("/world.png", methods=["GET", "HEAD"], tags=["viewer"],
                   summary="The world (sky) cube, rgbe8",
                   responses={200: {"content": {"image/png": {}}}})
    async def world():
        """The sky seen from the scene, as a cube in the maps' layout and rgbe8 encoding
        (depth +inf everywhere): the viewer's background. 404 when the world is dark."""
        data = await asyncio.to_thread(farm.world_png)
        if data is None:
            _bad(404, "path", "this scene's world does not emit", "not_found")
        return Response(data, media_type="image/png",
                        headers={"Cache-Control": "public, max-age=3600"})

    @app.api_route("/view.png", methods=["GET", "HEAD"], tags=["viewer"],
                   summary="The scene's view transform, a table of display colours",
                   response_class=FileResponse, responses={200: {"content": {"image/png": {}}}})
    def view():
        """Blender's view transform of the scene (AgX, Filmic, ... with its look and exposure)
        as a 3D table, 8-bit sRGB: the manifest's ``view`` gives its size and its log2 range
        (addon/core/view_lut.py). 404 for a store baked before it was made."""
        path = farm.root / VIEW_NAME
        if not path.is_file():
            _bad(404, "path", "this store has no view transform (bake it again)", "not_found")
        return FileResponse(path, media_type="image/png",
                            headers={"Cache-Control": "public, max-age=3600"})

    if (VIEWER_DIST / "index.html").is_file():
        pages = {p.name for p in VIEWER_DIST.glob("*.html")}
        if (VIEWER_DIST / "assets").is_dir():
            app.mount("/assets", StaticFiles(directory=VIEWER_DIST / "assets"), name="assets")

        @app.get("/", include_in_schema=False)
        def index():
            return FileResponse(VIEWER_DIST / "index.html")

        @app.get("/{page}", include_in_schema=False)
        def page(page: str):
            if page not in pages:
                _bad(404, "path", f"no page {page}", "not_found")
            return FileResponse(VIEWER_DIST / page)
    else:
        @app.get("/", include_in_schema=False)
        def placeholder():
            return HTMLResponse("<!doctype html><title>GI Map Tree farm</title>"
                                "<h1>GI Map Tree farm</h1><p>The viewer is not built yet. "
                                f'API: <a href="{API}/docs">{API}/docs</a>, '
                                f'<a href="{API}/scene">{API}/scene</a>.</p>')

    @app.exception_handler(StarletteHTTPException)  # FastAPI's, the router's and the parser's
    async def http_error(request, exc: StarletteHTTPException):
        detail = exc.detail if isinstance(exc.detail, list) else \
            [{"loc": [], "msg": str(exc.detail), "type": "http_error"}]
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:  # every method of the path, not only its first route's
            headers["Allow"] = ", ".join(allowed_methods(app, request.scope))
        return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def invalid(request, exc: RequestValidationError):
        # Pydantic's errors echo the input: a non-finite float (JSON's NaN, 1e400) would make
        # the answer itself invalid JSON. Keep loc, msg and type; the input only when finite.
        detail = [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")),
                   "type": str(e.get("type", "value_error"))} for e in exc.errors()]
        return JSONResponse({"detail": detail}, status_code=422)

    app.state.published = published.PublishedMaps(
        app, farm.root / published.FOLDER, centre_of=farm.maptree.centre,
        on_served=lambda n: setattr(farm, "bytes_served", farm.bytes_served + n),
        publish=farm.publish)
    return app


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

    def __init__(self, app, farm: "Farm"):
        self.app, self.farm = app, farm
        tree = farm.maptree.tree
        self.lo, self.hi = tree.min, tree.min + tree.size

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["path"] == f"{API}/locate" \
                and scope["method"] == "GET":
            body = self._answer(scope["query_string"])
            if body is not None:
                await send({"type": "http.response.start", "status": 200,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)

    def _answer(self, query: bytes) -> bytes | None:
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
            answer = self.farm.maptree.locate(p, light.decode() if light else None)
            return locate_response(self.farm, answer)
        except (ValueError, UnknownLight):
            return None  # the route says why


def asgi_app(farm: Farm, policy=None):
    """The farm's ASGI application: the guards of ``policy`` (farm/security.py; None: none,
    for embedding), published maps and plain locates, then the API and the viewer."""
    from .security import guard
    app = create_app(farm, token_required=policy is not None and policy.token is not None)
    app.state.published.app = FastLocate(app, farm)
    if policy is None:
        return app.state.published
    return guard(app.state.published, policy, routes=app.routes)
