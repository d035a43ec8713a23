"""The API's document: Swagger UI served offline, and one operationId per operation."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from .answers import API

DOCS_ASSETS = f"{API}/docs-assets"


def offline_docs(app: FastAPI) -> None:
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


def operation_ids_per_method(app: FastAPI) -> None:
    """One operationId per operation: FastAPI names a GET-and-HEAD route's operations after
    one of its methods, the same id twice (and warns). Each gets its own method's name."""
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
