"""Cycles render devices: where a bake or a farm worker path-traces its faces.

``--device`` (the bake CLI and ``farm serve``) takes one of :data:`CHOICES`: ``auto`` picks the
best GPU backend Cycles finds in this process (the devices it may see, e.g. Ray's
CUDA_VISIBLE_DEVICES), else the CPU; a named backend is that one, or a :class:`DeviceError`
saying what Cycles does see.
"""

from __future__ import annotations

import bpy

from ..core.settings import DEVICE_CHOICES as CHOICES
#: Cycles' GPU backends, best first (the order ``auto`` tries them).
GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")

#: Cycles' ``scene.cycles.device`` for face renders: "CPU", or "GPU" once :func:`select` found one.
RENDER_DEVICE = "CPU"
#: What :func:`select` chose, in words ("CPU", "OPTIX: NVIDIA H100"): for summaries and the store.
DESCRIPTION = "CPU"


class DeviceError(Exception):
    """The device asked for is not there: one line for the user."""


def _prefs():
    return bpy.context.preferences.addons["cycles"].preferences


def _devices(backend: str) -> list:
    """The devices of one GPU backend that Cycles sees here ([] when not built in, or none)."""
    prefs = _prefs()
    try:
        prefs.compute_device_type = backend
    except TypeError:  # not built into this Cycles
        return []
    prefs.get_devices()
    return [d for d in prefs.devices if d.type == backend]


def available() -> dict[str, list[str]]:
    """GPU backend -> names of its devices, for every backend with at least one device."""
    found = {b: [d.name for d in _devices(b)] for b in GPU_BACKENDS}
    return {b: names for b, names in found.items() if names}


def select(wanted: str = "auto") -> str:
    """Render on ``wanted`` (one of CHOICES) from now on; returns :data:`DESCRIPTION`."""
    global RENDER_DEVICE, DESCRIPTION
    wanted = wanted.lower()
    if wanted not in CHOICES:
        raise DeviceError(f"unknown device {wanted!r}; choose one of {', '.join(CHOICES)}")
    RENDER_DEVICE = DESCRIPTION = "CPU"
    if wanted == "cpu":
        return DESCRIPTION
    for backend in (GPU_BACKENDS if wanted == "auto" else (wanted.upper(),)):
        found = _devices(backend)
        if found:
            for d in _prefs().devices:
                d.use = d.type == backend
            RENDER_DEVICE = "GPU"
            DESCRIPTION = f"{backend}: {', '.join(d.name for d in found)}"
            return DESCRIPTION
    if wanted == "auto":
        return DESCRIPTION
    seen = available()
    there = "; ".join(f"{b}: {', '.join(n)}" for b, n in seen.items()) or "no GPU at all"
    raise DeviceError(f"no {wanted.upper()} device here (Cycles sees {there}); "
                      "use --device auto or cpu")
