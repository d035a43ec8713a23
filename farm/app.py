"""The farm's ASGI application, composed: the guard, published maps, plain locates, the API.

The parts, each in its room: farm/service.py (the Farm: map tree, writer, workers, events),
farm/routes.py (the API's routes by caller), farm/front.py (the body limit and the fast locate
path before the framework), farm/published.py (``/maps/``), farm/security.py (the guard),
farm/errors.py (every error's JSON), farm/openapi.py (the API's document at
``/api/v1/openapi.json``, Swagger UI at ``/api/v1/docs``).
"""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import FastAPI

from . import errors, openapi, published, routes
from .answers import API
from .front import MAX_BODY_BYTES, BodyLimit, FastLocate
from .service import Farm


def create_app(farm: Farm, token_required: bool = False, viewer=None) -> FastAPI:
    """The FastAPI app of ``farm`` (its lifespan starts and stops the farm), serving the viewer
    build in folder ``viewer`` (default routes.VIEWER_DIST); its ``state.published`` is the
    published-maps app in front of it (see asgi_app)."""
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
                  responses=errors.ERRORS)
    openapi.offline_docs(app)
    openapi.operation_ids_per_method(app)
    errors.install(app)
    app.add_middleware(BodyLimit, limit=MAX_BODY_BYTES)
    app.state.published = published.PublishedMaps(
        app, farm.root / published.FOLDER, centre_of=farm.maptree.centre,
        on_served=lambda n: setattr(farm, "bytes_served", farm.bytes_served + n),
        publish=farm.publish)
    app.include_router(routes.viewer_routes(farm, app.state.published))
    app.include_router(routes.light_routes(farm, token_required))
    app.include_router(routes.operator_routes(farm, token_required))
    viewer = routes.VIEWER_DIST if viewer is None else viewer
    assets = routes.viewer_assets(viewer)
    if assets is not None:
        app.router.routes.append(assets)
    app.include_router(routes.file_routes(farm, viewer))
    return app


def asgi_app(farm: Farm, policy=None, viewer=None):
    """The farm's ASGI application: the guards of ``policy`` (farm/security.py; None: none,
    for embedding), published maps and plain locates, then the API and the viewer (the build
    in folder ``viewer``, see create_app)."""
    from .security import guard
    app = create_app(farm, token_required=policy is not None and policy.token is not None,
                     viewer=viewer)
    app.state.published.app = FastLocate(app, farm)
    if policy is None:
        return app.state.published
    return guard(app.state.published, policy, routes=app.routes)
