"""Published maps: each node's encoded maps written once, immutable under a name of their content.

The writer thread encodes a node's maps into every transport encoding as soon as they are
stored, under ``published/`` in the store::

    published/<light key>/<level>/<node key>-<content hash>.png   rgbe8 (farm/encoding.py)
    published/<light key>/<level>/<node key>-<content hash>.exr   exr-half

The content hash is the hash of the node's EXR (Store.content_hash): a preview and the final
maps that replace it, or a re-bake, have different names, and a name's bytes never change. The
farm serves this folder at ``/maps/`` with :class:`PublishedMaps`, a small ASGI app (no routing,
validation or thread hop for a file in its memory cache); any static file server or CDN can
serve the same folder (``Cache-Control: immutable``), for instance nginx with ``location /maps/ { alias STORE/published/; }``.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import anyio

from addon.core import octree as oct
from addon.core.store import PUBLISHED_NAME, published_relpath

from . import errors

log = logging.getLogger("gimap.farm")

FOLDER = PUBLISHED_NAME
PREFIX = "/maps/"
EXTENSIONS = {"rgbe8": "png", "exr-half": "exr"}
MEDIA_TYPES = {"png": b"image/png", "exr": b"image/x-exr"}
CACHE_CONTROL = b"public, max-age=31536000, immutable"
#: Encoded maps kept in memory (a 32 px node is about 13 KB in rgbe8).
MEMORY_CACHE = 4096
_NAME = re.compile(r"^([0-9a-f]{16})/([0-9]{1,2})/([0-9]{1,20})-([0-9a-f]{1,32})\.(png|exr)$")


def relpath(light: str, key: int, content_hash: str, encoding: str) -> str:
    """Path of a published file inside ``published/`` (and of its URL under ``/maps/``)."""
    return published_relpath(light, key, content_hash, EXTENSIONS[encoding])


def url(light: str, key: int, content_hash: str, encoding: str = "rgbe8") -> str:
    return PREFIX + relpath(light, key, content_hash, encoding)


def centre_value(centre) -> bytes:
    """The X-Gimap-Centre header of a node captured at ``centre`` (x, y, z)."""
    return ",".join(f"{c:.9g}" for c in centre).encode()


def map_headers(light: str, key: int, content_hash: str, ext: str, centre: bytes | None,
                immutable: bool = True) -> list[tuple[bytes, bytes]]:
    """The headers of a node's maps wherever they are served (here, or the API's route): the
    ETag first, the caching, the capture point (``centre``: centre_value)."""
    headers = [(b"etag", f'"{light}-{key}-{content_hash}-{ext}"'.encode()),
               (b"cache-control", CACHE_CONTROL if immutable else b"no-cache"),
               (b"access-control-expose-headers", b"X-Gimap-Centre")]
    if centre is not None:
        headers.append((b"x-gimap-centre", centre))
    return headers


def parse(path: str):
    """(light key, key, content hash, extension) of a published name, or None for anything
    else."""
    m = _NAME.match(path)
    if m is None:
        return None
    light, level, key, content_hash, ext = m.groups()
    try:
        if oct.key_level(int(key)) != int(level):
            return None
    except ValueError:
        return None
    return light, int(key), content_hash, ext


class PublishedMaps:
    """ASGI middleware: ``GET|HEAD /maps/...`` from the published folder, the rest to ``app``.

    Runs on the event loop and never blocks it: a file not in the memory cache is read on a
    worker thread. Only this app fills the cache, from the event loop, so it needs no lock.
    ``centre_of(key)`` gives the X-Gimap-Centre header (the capture point); ``publish(key,
    light, content_hash)``, awaited when a file is missing, publishes a node's current maps (a
    store baked by the CLI has none published yet) and says their content hash.
    """

    def __init__(self, app, root: Path, centre_of=None, on_served=None, publish=None):
        self.app, self.root = app, Path(root)
        self.centre_of = centre_of
        self.publish = publish
        self.on_served = on_served or (lambda n: None)
        self._cache: dict[str, bytes] = {}
        self._centres: dict[int, tuple] = {}  # key -> (centre, its header value)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or not scope["path"].startswith(PREFIX):
            return await self.app(scope, receive, send)
        name = scope["path"][len(PREFIX):]
        parsed = parse(name)
        if scope["method"] not in ("GET", "HEAD"):
            return await errors.send(send, 405, ["method"], "only GET and HEAD",
                                     "method_not_allowed", [(b"allow", b"GET, HEAD")])
        data = None if parsed is None else await self.fetch(name, parsed[1], parsed[0],
                                                              parsed[2])
        if data is None:
            return await errors.send(send, 404, ["path"], "no such map", "not_found")
        light, key, content_hash, ext = parsed
        headers = map_headers(light, key, content_hash, ext,
                              None if self.centre_of is None else self._centre_header(key))
        etag = headers[0][1]
        for k, v in scope.get("headers") or ():
            if k == b"if-none-match" and v == etag:
                return await _plain(send, 304, b"", headers)
        headers += [(b"content-type", MEDIA_TYPES[ext]),
                    (b"content-length", str(len(data)).encode())]
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        body = b"" if scope["method"] == "HEAD" else data
        await send({"type": "http.response.body", "body": body})
        self.on_served(len(body))

    def _centre_header(self, key: int) -> bytes:
        centre = self.centre_of(key)
        known = self._centres.get(key)
        if known is None or known[0] != centre:  # formatted once per capture point
            known = (centre, centre_value(centre))
            self._centres[key] = known
        return known[1]

    async def fetch(self, name: str, key: int, light: str, content_hash: str) -> bytes | None:
        """A published file's bytes, published first if it holds the node's current maps and
        is not on disk yet; None when there is no such file."""
        data = await self.read(name)
        if data is None and self.publish is not None \
                and await self.publish(key, light, content_hash) == content_hash:
            data = await self.read(name)
        return data

    async def read(self, name: str) -> bytes | None:
        """A published file's bytes (memory first), or None when there is none. A file read
        from disk is checked first (:func:`intact`); a damaged one is removed and logged, and
        ``fetch`` publishes it again from the node's maps."""
        data = self._cache.get(name)
        if data is not None:
            return data
        path = self.root / name
        try:
            data = await anyio.to_thread.run_sync(_read_intact, path)
        except OSError:
            return None
        if data is None:
            return None
        if len(self._cache) >= MEMORY_CACHE:  # oldest first out (names never change)
            del self._cache[next(iter(self._cache))]
        self._cache[name] = data
        return data


def intact(data: bytes, ext: str) -> bool:
    """Whether a published file decodes whole. Both formats carry their own checksums, which a
    full decode verifies: PNG a CRC-32 per chunk and its image data's zlib Adler-32; OpenEXR's
    ZIP blocks zlib's Adler-32 (a flipped byte or a truncated file fails either)."""
    import io
    import cv2
    import numpy as np
    import OpenEXR
    if ext == "png":
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        return image is not None and image.ndim == 3 and image.shape[0] % 6 == 0
    try:
        with OpenEXR.File(io.BytesIO(data), separate_channels=True) as exr:
            for channel in exr.parts[0].channels.values():
                channel.pixels  # decoded: every block's checksum is checked
        return True
    except Exception:  # the bindings raise several kinds for a damaged file
        return False


def _read_intact(path: Path) -> bytes | None:
    """The bytes of a published file when they are intact; a damaged file is removed."""
    data = path.read_bytes()
    if intact(data, path.suffix.lstrip(".")):
        return data
    log.error("published map %s is damaged (it does not decode); removed, published again "
              "from the node's maps", path)
    path.unlink(missing_ok=True)
    return None


async def _plain(send, status: int, body: bytes, headers):
    await send({"type": "http.response.start", "status": status,
                "headers": headers + [(b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})
