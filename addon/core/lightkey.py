"""Light-state keys: canonical JSON of the dynamic lights' parameters, hashed to a short key.

Maps belong to (node key, light key). Two light states that differ only in dict order, in the
type of a number (1 against 1.0), in the sign of a zero, or in float noise below the quantum
give the same canonical JSON and so the same key. The quantum: each value is rounded to
LIGHT_ABSOLUTE_DECIMALS decimals (1e-9, so noise around zero vanishes), then to
LIGHT_SIGNIFICANT_DIGITS significant digits (relative noise below 5e-7 vanishes).
(Rounding is to the nearest 6-significant-digit decimal; two values either side of a rounding
midpoint still differ, as any quantisation must allow.)

With GI bases (addon.core.bases) the maps depend on the lights' placement alone: the key of such
a store hashes the placement (:func:`light_key` with ``intensity=False``: every parameter but
those in :data:`INTENSITY`), and a change of energy, colour or on/off keeps the key and its maps.

Locations are lengths in a scene that may lie far from the origin: they are rounded to
LIGHT_LOCATION_DECIMALS decimals (1e-6 scene units) and not to significant digits, so that two
positions 5 cm apart 1e5 m from the origin keep distinct keys (6 significant digits would merge
everything within 0.5 m there).
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
from typing import Any

from .tolerances import (LIGHT_ABSOLUTE_DECIMALS, LIGHT_KEY_HEX_DIGITS, LIGHT_LOCATION_DECIMALS,
                         LIGHT_SIGNIFICANT_DIGITS)

#: The parameters of a light that scale its GI (a basis) rather than change it.
INTENSITY = ("energy", "color", "on")
#: Parameters that are positions: quantised absolutely (see the module docstring).
_LENGTHS = {"location"}


def _canonical_value(value: Any, where: str, length: bool = False) -> Any:
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, numbers.Real):
        x = float(value)
        if not math.isfinite(x):
            raise ValueError(f"light parameter {where} is not finite: {value!r}")
        if length:
            x = round(x, LIGHT_LOCATION_DECIMALS)
        else:
            x = float(f"{round(x, LIGHT_ABSOLUTE_DECIMALS):.{LIGHT_SIGNIFICANT_DIGITS}g}")
        return 0.0 if x == 0 else x
    if isinstance(value, dict):
        return {str(k): _canonical_value(v, f"{where}.{k}", length or str(k) in _LENGTHS)
                for k, v in value.items()}
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        value = value.tolist() if hasattr(value, "tolist") else value
        return [_canonical_value(v, f"{where}[{i}]", length) for i, v in enumerate(value)]
    raise TypeError(f"light parameter {where} has unsupported type {type(value).__name__}")


def canonical_light_state(state: dict) -> str:
    """Canonical JSON text of a light state ``{light name: {parameter: value}}``."""
    if not isinstance(state, dict):
        raise TypeError("a light state is a dict of light name to parameters")
    canon = _canonical_value(state, "lights")
    return json.dumps(canon, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def placement(state: dict) -> dict:
    """A light state without its intensities (:data:`INTENSITY`): what GI bases depend on."""
    return {name: {k: v for k, v in params.items() if k not in INTENSITY}
            for name, params in state.items()}


def light_key(state: dict, intensity: bool = True) -> str:
    """Short hexadecimal key of a light state (SHA-256 of its canonical JSON); of its placement
    alone with ``intensity=False`` (a store baked with GI bases)."""
    text = canonical_light_state(state if intensity else placement(state))
    digest = hashlib.sha256(text.encode("ascii")).hexdigest()
    return digest[:LIGHT_KEY_HEX_DIGITS]


def is_light_key(text: str) -> bool:
    """True for a well-formed light key (it is then safe as a path component)."""
    return (isinstance(text, str) and len(text) == LIGHT_KEY_HEX_DIGITS
            and all(c in "0123456789abcdef" for c in text))
