"""The JSON bodies of the viewer's answers (locate, around) and the URLs of node maps.

An answer says what a viewer acts on: the leaf at its position, the node serving it (with the
URL of its maps) and what is queued. How it was found (the heat table, or a blocklisted node on
the path) is the operator's: ``/api/v1/stats`` counts heat-table hits, ``/api/v1/failures``
lists the blocklist.
"""

from __future__ import annotations

import json
from dataclasses import asdict

from . import encoding as enc
from . import published
from .maptree import Answer

#: The versioned prefix of every API path.
API = "/api/v1"


def map_url(key: int, light: str, content_hash: str | None,
            encoding: str = enc.DEFAULT_ENCODING) -> str:
    """URL of a node's maps: the published, immutable file when their content hash is known."""
    if content_hash:
        return published.url(light, key, content_hash, encoding)
    return f"{API}/nodes/{key}/maps?light={light}&encoding={encoding}"


def served_json(served) -> dict | None:
    if served is None:
        return None
    return {**asdict(served), "url": map_url(served.key, served.light_key, served.content_hash)}


def answer_json(answer: Answer) -> dict:
    return {"leaf": answer.leaf, "light_key": answer.light_key,
            "served": served_json(answer.served), "pending": answer.pending}


def around_json(answer: Answer, level: int, cells: dict) -> dict:
    """The body of an around answer: the locate answer, the level and the cells' nodes."""
    nodes, index = [], {}
    for served in cells.values():
        if served is not None and served not in index:
            index[served] = len(nodes)
            nodes.append(served_json(served))
    return {**answer_json(answer), "level": level, "nodes": nodes,
            "cells": [[cell, index[s] if s is not None else -1] for cell, s in cells.items()]}


def locate_body(answer: Answer) -> bytes:
    """The JSON body of a locate answer, encoded once per answer (a hot or a pending leaf's
    answer is given again and again)."""
    if answer.body is None:
        answer.body = json.dumps(answer_json(answer)).encode()
    return answer.body
