"""The viewer's warp shader in real headless Chromium against the numpy reference warp.

The shader chunk (viewer/src/shaders/gi_warp.glsl.js) runs as a full-screen pass over the same
world positions the numpy warp gets, into a float render target that is read back.
"""

import numpy as np
import pytest

from addon.core import warp
from support.geometry import view_positions

from helpers import room_with_pillar, textured_cube


def run_shader(page, positions, refs, fallback, fill):
    h, w = positions.shape[:2]
    valid = np.all(np.isfinite(positions), axis=-1)
    pos = np.concatenate([np.nan_to_num(positions), valid[..., None]], axis=-1).astype(np.float32)

    def pack(ref):
        rgba = np.concatenate([ref.gi, ref.depth[..., None]], axis=-1).astype(np.float32)
        data = rgba.reshape(-1)  # faces stacked: (6, N, N, 4) is (6N, N, 4) row-major
        return {"centre": ref.centre.tolist(), "n": ref.resolution,
                "data": np.where(np.isinf(data), 3.0e38, data).tolist()}

    spec = {"width": w, "height": h, "positions": pos.reshape(-1).tolist(), "fill": fill,
            "refs": [pack(r) for r in refs], "fallback": pack(fallback) if fallback else None}
    out = np.array(page.evaluate("spec => window.runWarp(spec)", spec), np.float32)
    return out.reshape(h, w, 4)


@pytest.fixture(scope="module")
def page(browser, viewer_farm):
    page = browser.new_page()
    page.goto(f"{viewer_farm.base}/warp_test.html")
    page.wait_for_function("window.warpReady === true", timeout=60000)
    yield page
    page.close()


@pytest.mark.parametrize("fill", [False, True])
def test_shader_matches_the_numpy_reference_warp(page, fill, artifacts):
    mesh = room_with_pillar()
    refs = [textured_cube(mesh, (0.0, 0.0, 0.0), 32, seed=1),
            textured_cube(mesh, (0.0, -1.5, 0.3), 32, seed=2)]
    fallback = textured_cube(mesh, (-1.0, 1.0, 0.5), 16, seed=3) if fill else None
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.35, 0.1)),
                      np.radians(75), 96, 64)
    positions = view_positions(mesh, cam)
    expected_gi, expected_used = warp.warp(positions, refs, fill=fill, fallback=fallback)
    out = run_shader(page, positions, refs, fallback, fill)
    used = np.rint(out[..., 3]).astype(int)
    agree = used == expected_used
    assert agree.mean() >= 0.99, f"codes agree on {agree.mean():.4f} of pixels"
    both = agree & (expected_used >= 0)
    assert both.sum() > 0.5 * used.size
    rel = np.abs(out[..., :3] - expected_gi) / np.maximum(np.abs(expected_gi), 1e-6)
    assert rel[both].max() <= 0.01, f"largest relative error {rel[both].max():.4f}"
    if not fill:
        holes = (used == warp.HOLE) == (expected_used == warp.HOLE)
        assert holes.mean() >= 0.99
    import cv2
    from support.preview import tonemap
    row = np.concatenate([tonemap(expected_gi), tonemap(out[..., :3])], axis=1)
    cv2.imwrite(str(artifacts / f"warp_shader_vs_numpy_fill{int(fill)}.png"),
                cv2.resize(row[..., ::-1], None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST))
