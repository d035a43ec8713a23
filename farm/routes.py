"""The farm's API routes, grouped by caller: the viewer's, the lights', the operator's, files.

Each ``*_routes(farm, ...)`` gives an APIRouter that farm/app.py includes. Positions are Blender
world coordinates (Z up, metres) validated against the scene's bounds in the schema; node keys
and light keys are validated before anything is looked up, and no request string ever becomes
a path. Async routes only read in-memory state (farm/maptree.py says how); a route that touches
the disk or waits for the writer is a plain function (FastAPI runs it on a worker thread).
"""

# No "from __future__ import annotations": FastAPI reads the routes' annotations, and those
# name this module's local types (axis(...), LightUpdate) at definition time.

import asyncio
import json
import logging
import math
import sqlite3
from pathlib import Path
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Path as PathParam, Query, Request, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, Response
from fastapi.security import HTTPBearer
from fastapi.staticfiles import StaticFiles
from starlette.routing import Mount
from pydantic import BaseModel, ConfigDict, Field, create_model

from addon.core import octree as oct
from addon.core.publish import manifest
from addon.core.store import GLTF_NAME, VIEW_NAME, WORLD_NAME, StoreError

from . import encoding as enc
from . import errors, published
from .answers import API, around_json, locate_body
from .front import client_of
from .maptree import UnknownLight
from .metrics import metrics_text

log = logging.getLogger("gimap.farm")

#: The viewer's production build (viewer/: ``npm run build``); ``serve --viewer`` names another.
VIEWER_DIST = Path(__file__).resolve().parents[1] / "viewer" / "dist"
MAX_KEY = (1 << (3 * oct.MAX_LEVEL + 1)) - 1
LIGHT_KEY_PATTERN = r"^[0-9a-f]{16}$"
CONTENT_HASH_PATTERN = r"^[0-9a-f]{1,32}$"
#: Lights may move at most this many scene diagonals outside the bounds.
LIGHT_REACH = 2.0
MAX_ENERGY = 1e7
#: The operator's token (farm/security.py checks it; declared here for the API's users).
OPERATOR = HTTPBearer(auto_error=False, scheme_name="operator token",
                      description="the operator's token: `--token` or GIMAP_FARM_TOKEN")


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
    return create_model(
        "LightUpdate", __config__=ConfigDict(extra="forbid"),
        location=(tuple[axes] | None, Field(None, description="Blender world position, metres")),
        rotation=(tuple[angle, angle, angle] | None, Field(None, description="Euler XYZ, radians")),
        color=(tuple[unit, unit, unit] | None, Field(None, description="linear RGB, 0..1")),
        energy=(float | None, Field(None, strict=True, ge=0, le=MAX_ENERGY, allow_inf_nan=False,
                                    description="Watts (Blender units)")),
        on=(bool | None, Field(None, strict=True)))


def secured(token_required: bool) -> dict:
    """Route arguments declaring the operator's token where the farm has one (a loopback farm
    without one lets writes through); farm/security.py checks it either way."""
    if not token_required:
        return {}
    return {"dependencies": [Depends(OPERATOR)],
            "responses": {401: {"model": errors.ErrorBody,
                                "description": "The operator's token is needed"}}}


def viewer_routes(farm, published_maps) -> APIRouter:
    """What a viewer asks: the manifest, locate, around, a node's maps, the events.
    ``published_maps``: the PublishedMaps app (node maps are read through its cache)."""
    router = APIRouter(tags=["viewer"])
    tree = farm.maptree.tree
    lo, hi = tree.min, tree.min + tree.size

    def axis(i: int, name: str):
        return Annotated[float, Query(allow_inf_nan=False, ge=float(lo[i]), le=float(hi[i]),
                                      description=f"Blender world {name}, inside the bounds")]

    @router.api_route(f"{API}/scene", methods=["GET", "HEAD"], summary="Scene manifest")
    def scene():
        return {**manifest(farm.meta, tree, farm.resolution, farm.maptree.light_key,
                           farm.maptree.lights, "/scene.glb",
                           "/world.png" if (farm.root / WORLD_NAME).is_file() else None,
                           "/view.png" if (farm.root / VIEW_NAME).is_file() else None),
                "encodings": sorted(enc.ENCODINGS), "default_encoding": enc.DEFAULT_ENCODING,
                "rendering": farm.rendering, "not_rendering": farm.not_rendering,
                "backend": farm.backend_name}

    @router.get(f"{API}/locate", summary="Node to use at a position")
    async def locate(request: Request, x: axis(0, "x"), y: axis(1, "y"), z: axis(2, "z"),
                     light: Annotated[str | None, Query(pattern=LIGHT_KEY_PATTERN)] = None):
        try:
            answer = farm.maptree.locate((x, y, z), light, client_of(request.scope))
        except UnknownLight as err:
            errors.bad(404, "query.light", err.args[0], "not_found")
        except ValueError as err:
            errors.bad(422, "query.x", str(err))
        return Response(locate_body(answer), media_type="application/json")

    @router.get(f"{API}/around",
                summary="The camera's node and the nodes serving the cells around it")
    async def around(request: Request, x: axis(0, "x"), y: axis(1, "y"), z: axis(2, "z"),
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
            answer, lv, cells = farm.maptree.around((x, y, z), light, level,
                                                    client_of(request.scope))
        except UnknownLight as err:
            errors.bad(404, "query.light", err.args[0], "not_found")
        except ValueError as err:
            errors.bad(422, "query.x", str(err))
        return Response(json.dumps(around_json(answer, lv, cells)).encode(),
                        media_type="application/json")

    @router.get(f"{API}/nodes/{{key}}/maps", summary="A node's encoded maps",
                responses={200: {"content": {"image/png": {}, "image/x-exr": {}}},
                           304: {"description": "Not modified"}})
    async def node_maps(request: Request, key: Annotated[int, PathParam(ge=1, le=MAX_KEY)],
                        light: Annotated[str, Query(pattern=LIGHT_KEY_PATTERN)],
                        encoding: Literal["rgbe8", "exr-half"] = enc.DEFAULT_ENCODING,
                        v: Annotated[str | None, Query(pattern=CONTENT_HASH_PATTERN, description=(
                            "the maps' content hash: the answer is immutable when it is "
                            "theirs"))] = None):
        try:
            level = oct.key_level(key)
        except ValueError as err:  # a well-formed integer that names no node
            errors.bad(404, "path.key", str(err), "not_found")
        if level > tree.depth:
            errors.bad(404, "path.key", f"node {key} is below the tree's depth {tree.depth}",
                       "not_found")
        content_hash = farm.maptree.content_hash(key, light)
        if not farm.maptree.has_maps(key, light) or content_hash is None:
            errors.bad(404, "path.key", f"node {key} has no maps for light key {light}",
                       "not_found")
        # Immutable only under the hashed URL: a preview is replaced by the final maps.
        headers = published.map_headers(light, key, content_hash, published.EXTENSIONS[encoding],
                                        published.centre_value(farm.maptree.centre(key)),
                                        immutable=v == content_hash)
        headers = {k.decode(): val.decode() for k, val in headers}
        if request.headers.get("if-none-match") == headers["etag"]:
            return Response(status_code=304, headers=headers)
        data = await published_maps.fetch(
            published.relpath(light, key, content_hash, encoding), key, light, content_hash)
        if data is None:
            errors.bad(404, "path.key", f"node {key}'s maps were replaced; ask again",
                       "not_found")
        farm.bytes_served += len(data)
        return Response(data, media_type=enc.ENCODINGS[encoding], headers=headers)

    @router.websocket(f"{API}/events")
    async def events(ws: WebSocket):
        await farm.events.serve(ws, lambda: farm.light_announced)

    return router


def light_routes(farm, token_required: bool) -> APIRouter:
    """The dynamic lights: read by every viewer, changed by the operator for every visitor."""
    router = APIRouter(tags=["lights"])
    LightUpdate = light_update_model(farm.maptree.tree)
    light_names = sorted(farm.maptree.lights) or ["light"]

    @router.api_route(f"{API}/lights", methods=["GET", "HEAD"],
                      summary="Dynamic lights and the light key")
    def get_lights():
        return {"light_key": farm.maptree.light_key, "lights": farm.maptree.lights}

    @router.put(f"{API}/lights/{{name}}", summary="Change a dynamic light",
                **secured(token_required))
    def put_light(name: Annotated[str, PathParam(max_length=64, examples=light_names)],
                  update: LightUpdate):
        """Shared by every visitor: the farm re-renders GI for the new light state."""
        changes = {k: list(v) if isinstance(v, tuple) else v
                   for k, v in update.model_dump(exclude_none=True).items()}
        try:
            event = farm.change_light(name, changes)
        except KeyError:
            errors.bad(404, "path.name", f"no dynamic light named {name!r}", "not_found")
        except (OSError, sqlite3.Error, StoreError, TimeoutError) as err:
            log.error("light change of %s not made: the store cannot record it: %s", name, err)
            errors.bad(503, "path.name", f"the store cannot record the light change ({err}); "
                       "nothing changed", "service_unavailable")
        return {k: event[k] for k in ("seq", "light_key", "lights")}

    return router


def operator_routes(farm, token_required: bool) -> APIRouter:
    """What an operator reads and clears: the blocklist, the workers, the metrics."""
    router = APIRouter(tags=["operator"])

    @router.delete(f"{API}/failures", summary="Clear the blocklist", **secured(token_required))
    def clear_failures():
        """Forget every recorded failure: blocklisted nodes are rendered again when asked
        for (after the cause, a bad material, a missing texture, is fixed)."""
        return {"cleared": [{"key": k, "light_key": lk} for k, lk in farm.clear_failures()]}

    @router.delete(f"{API}/failures/{{key}}", summary="Clear one node's failures",
                   **secured(token_required))
    def clear_node_failures(key: Annotated[int, PathParam(ge=1, le=MAX_KEY)]):
        """Forget the failures recorded for one node, for every light key."""
        return {"cleared": [{"key": k, "light_key": lk} for k, lk in farm.clear_failures(key)]}

    @router.get(f"{API}/failures", summary="Blocklisted nodes")
    def failures():
        """Nodes whose renders failed too often for a light key: never queued again for it."""
        return {"blocked": [{"key": k, "light_key": lk, "attempts": n}
                            for k, lk, n in farm.maptree.blocklist()]}

    @router.get(f"{API}/workers", summary="Render workers")
    def workers():
        """The live render workers (slot, pid, Ray node, device) of the backend."""
        sup = farm.supervisor
        return {"backend": farm.backend_name, "workers": sup.describe() if sup else [],
                "not_rendering": farm.not_rendering or (sup.cannot_start if sup else None)}

    @router.get(f"{API}/stats", summary="Prometheus metrics",
                responses={200: {"content": {"text/plain": {}}}})
    def stats():
        body, media_type = metrics_text(farm)
        return Response(body, media_type=media_type)

    return router


def file_routes(farm, viewer: Path = VIEWER_DIST) -> APIRouter:
    """The scene's files (glTF, world, view transform) and the pages of the viewer build in
    folder ``viewer`` (its assets are a mount of their own: viewer_assets)."""
    router = APIRouter(tags=["viewer"])

    @router.api_route("/scene.glb", methods=["GET", "HEAD"],
                      summary="The scene as glTF binary", response_class=FileResponse,
                      responses={200: {"content": {"model/gltf-binary": {}}}})
    def gltf():
        path = farm.root / GLTF_NAME
        if not path.is_file():
            errors.bad(404, "path", "this store has no scene.glb", "not_found")
        return FileResponse(path, media_type="model/gltf-binary")

    @router.api_route("/world.png", methods=["GET", "HEAD"],
                      summary="The world (sky) cube, rgbe8",
                      responses={200: {"content": {"image/png": {}}}})
    async def world():
        """The sky seen from the scene, as a cube in the maps' layout and rgbe8 encoding
        (depth +inf everywhere): the viewer's background. 404 when the world is dark."""
        data = await asyncio.to_thread(farm.world_png)
        if data is None:
            errors.bad(404, "path", "this scene's world does not emit", "not_found")
        return Response(data, media_type="image/png",
                        headers={"Cache-Control": "public, max-age=3600"})

    @router.api_route("/view.png", methods=["GET", "HEAD"],
                      summary="The scene's view transform, a table of display colours",
                      response_class=FileResponse,
                      responses={200: {"content": {"image/png": {}}}})
    def view():
        """Blender's view transform of the scene (AgX, Filmic, ... with its look and exposure)
        as a 3D table, 8-bit sRGB: the manifest's ``view`` gives its size and its log2 range
        (addon/core/view_lut.py). 404 for a store baked before it was made."""
        path = farm.root / VIEW_NAME
        if not path.is_file():
            errors.bad(404, "path", "this store has no view transform (bake it again)",
                       "not_found")
        return FileResponse(path, media_type="image/png",
                            headers={"Cache-Control": "public, max-age=3600"})

    if (viewer / "index.html").is_file():
        pages = {p.name for p in viewer.glob("*.html")}

        @router.get("/", include_in_schema=False)
        def index():
            return FileResponse(viewer / "index.html")

        @router.get("/{page}", include_in_schema=False)
        def page(page: str):
            if page not in pages:
                errors.bad(404, "path", f"no page {page}", "not_found")
            return FileResponse(viewer / page)
    else:
        @router.get("/", include_in_schema=False)
        def placeholder():
            return HTMLResponse("<!doctype html><title>GI Map Tree farm</title>"
                                "<h1>GI Map Tree farm</h1><p>The viewer is not built yet. "
                                f'API: <a href="{API}/docs">{API}/docs</a>, '
                                f'<a href="{API}/scene">{API}/scene</a>.</p>')

    return router


def viewer_assets(viewer: Path = VIEWER_DIST) -> Mount | None:
    """The assets of the viewer build in folder ``viewer`` at /assets (None before
    ``npm run build``)."""
    if not (viewer / "index.html").is_file() or not (viewer / "assets").is_dir():
        return None
    return Mount("/assets", StaticFiles(directory=viewer / "assets"), name="assets")
