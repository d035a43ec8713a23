"""The farm's HTTP API (FastAPI): manifest, locate, node maps, lights, events, stats, viewer files.

Routes are versioned under ``/api/v1`` and described by the OpenAPI document at
``/api/v1/openapi.json``. Positions are Blender world coordinates (Z up, metres); the manifest
gives the matrix to three.js space. Every bad input is a 4xx with a JSON body naming the field;
no request string ever becomes a path (node keys and light keys are validated first).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import Annotated, Literal

from fastapi import FastAPI, HTTPException, Path as PathParam, Query, Request, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, PlainTextResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field
from starlette.websockets import WebSocketDisconnect

from addon.core import octree as oct
from addon.core.settings import BakeSettings, preview_settings
from addon.core.store import GLTF_NAME, Store
from addon.core.tolerances import LIGHT_CHANGE_TOLERANCE

from . import encoding as enc
from .maptree import Answer, MapTree
from .workers import Supervisor

API = "/api/v1"
VIEWER_DIST = Path(__file__).resolve().parents[1] / "viewer" / "dist"
MAX_BODY_BYTES = 16 * 1024
MAX_KEY = (1 << (3 * oct.MAX_LEVEL + 1)) - 1
LIGHT_KEY_PATTERN = r"^[0-9a-f]{16}$"
VERSION_PATTERN = r"^[0-9a-f]{1,32}$"
#: Lights may move at most this many scene diagonals outside the bounds.
LIGHT_REACH = 2.0
MAX_ENERGY = 1e7
ENCODED_CACHE = 512


class LightUpdate(BaseModel):
    """New parameters of one dynamic light; fields left out keep their values."""

    model_config = ConfigDict(extra="forbid")
    location: list[Annotated[float, Field(allow_inf_nan=False)]] | None = Field(
        None, min_length=3, max_length=3, description="Blender world position, metres")
    rotation: list[Annotated[float, Field(allow_inf_nan=False, ge=-100, le=100)]] | None = Field(
        None, min_length=3, max_length=3, description="Euler XYZ, radians")
    color: list[Annotated[float, Field(allow_inf_nan=False, ge=0, le=1)]] | None = Field(
        None, min_length=3, max_length=3, description="linear RGB, 0..1")
    energy: float | None = Field(None, ge=0, le=MAX_ENERGY, allow_inf_nan=False,
                                 description="Watts (Blender units)")
    on: bool | None = None


class EventHub:
    """Fan-out of JSON events to WebSocket subscribers; publish() is safe from any thread."""

    def __init__(self):
        self.loop: asyncio.AbstractEventLoop | None = None
        self.queues: set[asyncio.Queue] = set()

    def publish(self, event: dict) -> None:
        if self.loop is None:
            return
        for q in list(self.queues):
            self.loop.call_soon_threadsafe(q.put_nowait, event)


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
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:
                raise _TooLarge()
            return message

        try:
            await self.app(scope, limited, send)
        except _TooLarge:
            await _too_large(send, self.limit)


class _TooLarge(Exception):
    pass


async def _too_large(send, limit):
    body = json.dumps({"detail": [{"loc": ["body"], "msg": f"body over {limit} bytes"}]}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json")]})
    await send({"type": "http.response.body", "body": body})


class Farm:
    """Everything the API serves from: the store, the map tree, the workers and the events."""

    def __init__(self, store_root, blend=None, workers: int = 1, heat_capacity=None,
                 task_timeout: float = 300.0, max_renders: int = 50,
                 memory_limit_mb: float = 4096.0, heat_flush_seconds: float = 10.0,
                 split_tolerance: float | None = None,
                 light_change_tolerance: float | None = LIGHT_CHANGE_TOLERANCE,
                 progressive: bool = True):
        self.store = Store(store_root)
        self.maptree = MapTree(self.store, heat_capacity=heat_capacity)
        if split_tolerance is not None:  # else the store's (an adaptive bake sets it)
            self.maptree.split_tolerance = split_tolerance or None
        self.events = EventHub()
        meta = self.store.meta
        settings = meta.get("bake_settings") or {"resolution": self.store.resolution}
        self.settings = BakeSettings(**settings)
        blend = blend or meta.get("blend_path")
        self.blend = Path(blend) if blend and Path(blend).is_file() else None
        self.supervisor = None
        if self.blend is not None and workers > 0:
            self.supervisor = Supervisor(self.maptree, self.blend, workers,
                                         self.settings.to_json(), task_timeout=task_timeout,
                                         max_renders=max_renders, memory_limit_mb=memory_limit_mb,
                                         on_ready=self._on_ready,
                                         change_tolerance=light_change_tolerance or None,
                                         progressive=progressive)
        self.heat_flush_seconds = heat_flush_seconds
        self._flusher = None
        self._stop = threading.Event()
        self._encoded: collections.OrderedDict = collections.OrderedDict()
        self._encoded_lock = threading.Lock()
        self.bytes_served = 0
        self.started = time.time()

    def start(self) -> None:
        if self.supervisor:
            self.supervisor.start()
        self._flusher = threading.Thread(target=self._flush_loop, daemon=True, name="gimap-heat")
        self._flusher.start()

    def stop(self) -> None:
        self._stop.set()
        if self.supervisor:
            self.supervisor.stop()
        self.maptree.flush_heat()
        self.store.close()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.heat_flush_seconds):
            self.maptree.flush_heat()

    def _on_ready(self, key: int, light: str) -> None:
        version = self.maptree.version(key, light)
        quality = "preview" if version == preview_settings(self.settings).hash else "final"
        self.events.publish({"type": "node_ready", "key": key, "level": oct.key_level(key),
                             "light_key": light, "url": map_url(key, light, version=version),
                             "quality": quality})

    def cached(self, key: int, light: str, encoding: str, version: str | None) -> bytes | None:
        """Encoded maps already at hand: a hot leaf's (the heat table), else the LRU's."""
        hot = self.maptree.heat_table.peek(key, light)
        if hot is not None and hot.served.version == version and encoding in hot.encoded:
            return hot.encoded[encoding]
        ident = (key, light, encoding, version)
        with self._encoded_lock:
            data = self._encoded.get(ident)
            if data is not None:
                self._encoded.move_to_end(ident)
        if data is not None and hot is not None and hot.served.version == version:
            hot.encoded[encoding] = data
        return data

    def encoded(self, key: int, light: str, encoding: str, version: str | None) -> bytes:
        """Encoded maps of (key, light) at ``version``, from a small LRU of immutable payloads."""
        data = self.cached(key, light, encoding, version)
        if data is not None:
            return data
        maps = self.maptree.read_map(key, light)
        data = enc.encode(maps, encoding)
        if self.maptree.version(key, light) != version:
            return data  # replaced while we read (a preview's final maps): do not cache it
        hot = self.maptree.heat_table.peek(key, light)
        if hot is not None and hot.served.version == version:
            hot.encoded[encoding] = data
        with self._encoded_lock:
            self._encoded[(key, light, encoding, version)] = data
            while len(self._encoded) > ENCODED_CACHE:
                self._encoded.popitem(last=False)
        return data


def map_url(key: int, light: str, encoding: str = enc.DEFAULT_ENCODING,
            version: str | None = None) -> str:
    """URL of a node's maps; ``version`` (the maps' settings hash) makes it immutable: a
    preview and the full-quality maps that replace it have different URLs."""
    url = f"{API}/nodes/{key}/maps?light={light}&encoding={encoding}"
    return url + f"&v={version}" if version else url


def _answer_json(answer: Answer) -> dict:
    served = None
    if answer.served is not None:
        served = {**asdict(answer.served), "url": map_url(answer.served.key,
                                                          answer.served.light_key,
                                                          version=answer.served.version)}
    return {"leaf": answer.leaf, "light_key": answer.light_key, "served": served,
            "is_leaf": answer.is_leaf, "pending": answer.pending,
            "from_heat_table": answer.from_heat_table}


def _bad(status: int, field: str, message: str):
    raise HTTPException(status, detail=[{"loc": [field], "msg": message}])


def create_app(farm: Farm) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app):
        farm.events.loop = asyncio.get_running_loop()
        farm.start()
        try:
            yield
        finally:
            farm.stop()

    app = FastAPI(title="GI Map Tree farm", version="1", lifespan=lifespan,
                  openapi_url=f"{API}/openapi.json", docs_url=f"{API}/docs", redoc_url=None)
    app.add_middleware(BodyLimit, limit=MAX_BODY_BYTES)
    tree = farm.maptree.tree

    @app.get(f"{API}/scene", tags=["viewer"], summary="Scene manifest")
    def scene():
        meta = farm.store.meta
        return {"scene": meta.get("scene"), "bounds": {"min": list(tree.bounds_min),
                                                       "max": list(tree.bounds_max)},
                "depth": tree.depth, "resolution": farm.store.resolution,
                "three_matrix": meta.get("three_matrix"), "light_key": farm.maptree.light_key,
                "lights": farm.maptree.lights, "static_lights": meta.get("static_lights", {}),
                "gltf_url": "/scene.glb",
                "encodings": sorted(enc.ENCODINGS), "default_encoding": enc.DEFAULT_ENCODING,
                "rendering": farm.supervisor is not None}

    @app.get(f"{API}/locate", tags=["viewer"], summary="Node to use at a position")
    async def locate(x: Annotated[float, Query(allow_inf_nan=False)],
               y: Annotated[float, Query(allow_inf_nan=False)],
               z: Annotated[float, Query(allow_inf_nan=False)],
               light: Annotated[str | None, Query(pattern=LIGHT_KEY_PATTERN)] = None):
        try:
            answer = farm.maptree.locate((x, y, z), light)
        except ValueError as err:
            _bad(422, "query.x", str(err))
        return _answer_json(answer)

    @app.get(f"{API}/nodes/{{key}}/maps", tags=["viewer"], summary="A node's encoded maps",
             responses={200: {"content": {"image/png": {}, "image/x-exr": {}}}})
    async def node_maps(request: Request, key: Annotated[int, PathParam(ge=1, le=MAX_KEY)],
                  light: Annotated[str, Query(pattern=LIGHT_KEY_PATTERN)],
                  encoding: Literal["rgbe8", "exr-half"] = enc.DEFAULT_ENCODING,
                  v: Annotated[str | None, Query(pattern=VERSION_PATTERN)] = None):
        try:
            level = oct.key_level(key)
        except ValueError as err:
            _bad(422, "path.key", str(err))
        if level > tree.depth:
            _bad(404, "path.key", f"node {key} is below the tree's depth {tree.depth}")
        if not farm.maptree.has_maps(key, light):
            _bad(404, "path.key", f"node {key} has no maps for light key {light}")
        version = farm.maptree.version(key, light)
        etag = f'"{light}-{key}-{encoding}-{version}"'
        # Immutable only under the versioned URL: a preview is replaced by the final maps.
        cache = "public, max-age=31536000, immutable" if v == version else "no-cache"
        centre = ",".join(f"{c:.9g}" for c in farm.maptree.centre(key))
        headers = {"ETag": etag, "Cache-Control": cache, "X-Gimap-Centre": centre,
                   "Access-Control-Expose-Headers": "X-Gimap-Centre"}
        if request.headers.get("if-none-match") == etag:
            return Response(status_code=304, headers=headers)
        data = farm.cached(key, light, encoding, version)
        if data is None:  # read and encode off the event loop
            data = await run_in_threadpool(farm.encoded, key, light, encoding, version)
        farm.bytes_served += len(data)
        return Response(data, media_type=enc.ENCODINGS[encoding], headers=headers)

    @app.get(f"{API}/lights", tags=["lights"], summary="Dynamic lights and the light key")
    def get_lights():
        return {"light_key": farm.maptree.light_key, "lights": farm.maptree.lights}

    @app.put(f"{API}/lights/{{name}}", tags=["lights"], summary="Change a dynamic light")
    def put_light(name: Annotated[str, PathParam(max_length=64)], update: LightUpdate):
        lights = json.loads(json.dumps(farm.maptree.lights))
        if name not in lights:
            _bad(404, "path.name", f"no dynamic light named {name!r}")
        if update.location is not None:
            lo, hi = tree.min, tree.min + tree.size
            reach = LIGHT_REACH * max(float(math.dist(lo, hi)), 1e-9)
            if any(v < a - reach or v > b + reach for v, a, b in zip(update.location, lo, hi)):
                _bad(422, "body.location", "location is too far outside the scene bounds")
        lights[name].update(update.model_dump(exclude_none=True))
        key = farm.maptree.set_lights(lights)
        farm.events.publish({"type": "light_changed", "light_key": key, "lights": lights})
        return {"light_key": key, "lights": lights}

    @app.get(f"{API}/stats", tags=["operator"], summary="Prometheus metrics",
             response_class=PlainTextResponse)
    def stats():
        mt, ws = farm.maptree, (farm.supervisor.stats if farm.supervisor else None)
        lines = []

        def metric(name, kind, value, help_text):
            lines.extend([f"# HELP gimap_{name} {help_text}", f"# TYPE gimap_{name} {kind}",
                          f"gimap_{name} {value}"])

        metric("locates_total", "counter", mt.counters["locates"],
               "locate requests answered")
        metric("heat_hits_total", "counter", mt.heat_table.hits, "heat table hits")
        metric("heat_misses_total", "counter", mt.heat_table.misses, "heat table misses")
        metric("heat_hit_rate", "gauge", f"{mt.heat_table.hit_rate:.6f}", "heat table hit rate")
        metric("heat_table_size", "gauge", len(mt.heat_table), "leaves in the heat table")
        metric("queue_depth", "gauge", len(mt.queue), "render tasks queued")
        metric("tasks_dropped_total", "counter", mt.queue.dropped, "queued tasks dropped")
        metric("renders_total", "counter", ws.renders if ws else 0, "nodes rendered")
        metric("previews_total", "counter", ws.previews if ws else 0,
               "fast low-sample renders delivered before the full-quality one")
        metric("carried_over_total", "counter", ws.carried_over if ws else 0,
               "maps carried over to a new light key without a render")
        metric("not_needed_total", "counter", ws.not_needed if ws else 0,
               "nodes found not needed (their ancestor predicts them)")
        metric("probe_renders_total", "counter", ws.probes if ws else 0, "probe cubes rendered")
        metric("render_seconds_total", "counter", f"{ws.render_seconds if ws else 0:.3f}",
               "seconds spent rendering")
        metric("render_failures_total", "counter", ws.failures if ws else 0, "tasks failed")
        metric("worker_restarts_total", "counter", ws.restarts if ws else 0, "workers replaced")
        metric("worker_recycles_total", "counter", ws.recycles if ws else 0, "workers recycled")
        metric("light_changes_total", "counter", mt.counters["light_changes"], "light changes")
        metric("bytes_served_total", "counter", farm.bytes_served, "map bytes sent")
        return "\n".join(lines) + "\n"

    @app.websocket(f"{API}/events")
    async def events(ws: WebSocket):
        await ws.accept()
        q: asyncio.Queue = asyncio.Queue(maxsize=1024)
        farm.events.queues.add(q)
        try:
            await ws.send_json({"type": "hello", "light_key": farm.maptree.light_key})
            while True:
                await ws.send_json(await q.get())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            farm.events.queues.discard(q)

    @app.get("/scene.glb", tags=["viewer"], summary="The scene as glTF binary")
    def gltf():
        path = farm.store.root / GLTF_NAME
        if not path.is_file():
            _bad(404, "path", "this store has no scene.glb")
        return FileResponse(path, media_type="model/gltf-binary")

    if (VIEWER_DIST / "index.html").is_file():
        app.mount("/", StaticFiles(directory=VIEWER_DIST, html=True), name="viewer")
    else:
        @app.get("/", include_in_schema=False)
        def placeholder():
            return HTMLResponse("<!doctype html><title>GI Map Tree farm</title>"
                                "<h1>GI Map Tree farm</h1><p>The viewer is not built yet. "
                                f'API: <a href="{API}/docs">{API}/docs</a>, '
                                f'<a href="{API}/scene">{API}/scene</a>.</p>')

    @app.exception_handler(HTTPException)
    async def http_error(request, exc: HTTPException):
        detail = exc.detail if isinstance(exc.detail, list) else [{"loc": [], "msg": exc.detail}]
        return JSONResponse({"detail": detail}, status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    return app
