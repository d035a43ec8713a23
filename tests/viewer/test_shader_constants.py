"""The shader's named tolerances (viewer/src/shaders/gi_warp.glsl.js) equal the numpy reference's
(addon/core/tolerances.py, warp.py): the two warps are one algorithm."""

import re
from pathlib import Path

import pytest

from addon.core import blend, tolerances, warp

SHADER = Path(__file__).parents[2] / "viewer" / "src" / "shaders" / "gi_warp.glsl.js"


def shader_constants() -> dict[str, float]:
    text = SHADER.read_text()
    return {m[1]: float(m[2]) for m in
            re.finditer(r"^export const ([A-Z_]+) = (-?[0-9.]+);", text, re.MULTILINE)}


@pytest.mark.parametrize("name", ["DEPTH_REL_TOL", "DEPTH_TEXEL_TOL", "HOLE_FILL_RADIUS",
                                  "SOFT_DEPTH_SCALE", "WRAP_FLOOR", "FALLBACK_WEIGHT",
                                  "NEAREST_NODES"])
def test_the_shader_uses_the_reference_tolerances(name):
    assert shader_constants()[name] == getattr(tolerances, name)


def test_the_shader_hole_fill_is_the_reference_one():
    assert shader_constants()["HOLE_FILL_TOL_SCALE"] == warp.HOLE_FILL_TOL_SCALE


def test_the_shader_kernel_is_the_reference_one():
    assert shader_constants()["SMALL_SET_RADIUS"] == blend.SMALL_SET_RADIUS
