"""Overlay geometry: box counts, edges on the node boxes, colours per status."""

import numpy as np
from numpy.testing import assert_allclose

from addon.core import overlay
from addon.core.octree import Octree

TREE = Octree((0, 0, 0), (2, 4, 1), 3)


def test_box_count_and_vertex_layout():
    vertices, colors, keys = overlay.box_lines(TREE, {}, 2)
    assert len(keys) == 1 + 8 + 64
    assert vertices.shape == (24 * 73, 3) and colors.shape == (24 * 73, 4)
    root = vertices[:24]
    assert_allclose(root.min(axis=0), (0, 0, 0)) and assert_allclose(root.max(axis=0), (2, 4, 1))
    # every edge is axis-aligned and as long as the box side
    d = np.abs(root[1::2] - root[0::2])
    assert np.all((d > 0).sum(axis=1) == 1)
    assert sorted(np.round(d.max(axis=1), 6).tolist()) == [1] * 4 + [2] * 4 + [4] * 4


def test_colours_follow_status_and_heat():
    statuses = {1: "baked", 8: "queued", 9: "skipped-invalid", 10: "skipped-not-needed"}
    _, colors, keys = overlay.box_lines(TREE, statuses, 1, heat={11: 50}, hot_threshold=10)
    per_box = colors[::24]
    expect = {1: "baked", 8: "queued", 9: "skipped-invalid", 10: "skipped-not-needed",
              12: "missing"}
    for key, status in expect.items():
        i = keys.tolist().index(key)
        assert_allclose(per_box[i], overlay.STATUS_COLORS[status])
    assert_allclose(per_box[keys.tolist().index(11)], overlay.HOT_COLOR)


def test_max_level_is_clamped_to_the_depth():
    _, _, keys = overlay.box_lines(TREE, {}, 9)
    assert len(keys) == sum(8 ** l for l in range(4))


def test_estimate_scales_with_nodes():
    e1 = overlay.estimate_bake(10, 0.5, 32)
    e2 = overlay.estimate_bake(20, 0.5, 32)
    assert e1["seconds"] == 30.0 and e2["bytes"] == 2 * e1["bytes"]
