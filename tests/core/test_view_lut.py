"""The view transform's table (addon/core/view_lut.py): its layout, and the lookup the viewer does."""

import numpy as np
import pytest

from addon.core import view_lut


def test_the_lattice_is_laid_out_as_a_3d_texture():
    n = 5
    x = view_lut.axis(n)
    assert x[0] == 0.0 and x[1] == 2.0 ** (view_lut.LO + (view_lut.HI - view_lut.LO) / 4)
    assert x[-1] == 2.0 ** view_lut.HI and np.all(np.diff(x) > 0)
    grid = view_lut.lattice(n)
    assert grid.shape == (n * n, n, 3)
    r, g, b = 3, 1, 4
    assert tuple(grid[b * n + g, r]) == pytest.approx((x[r], x[g], x[b]), rel=1e-6)


def test_lattice_points_look_up_their_own_entry():
    n = 7
    rng = np.random.default_rng(1)
    table = rng.integers(0, 256, (n * n, n, 3)).astype(np.float64)
    grid = view_lut.lattice(n).astype(np.float64)
    # float32 lattice values sit a hair off the points: within a thousandth of an entry's step.
    assert np.abs(view_lut.apply(table, grid) - table).max() < 0.5


def test_between_points_the_lookup_is_linear_in_log2():
    """A table that is each channel's log coordinate itself returns that coordinate: halfway in
    stops between two points gives the mean of their entries, and each channel is its own."""
    n = 9
    t = np.linspace(0.0, 255.0, n)
    b, g, r = np.meshgrid(t, t, t, indexing="ij")
    table = np.stack([r, g, b], axis=-1).reshape(n * n, n, 3)
    step = (view_lut.HI - view_lut.LO) / (n - 1)
    mid = 2.0 ** (view_lut.LO + 2.5 * step)  # between points 2 and 3
    out = view_lut.apply(table, np.array([[mid, view_lut.axis(n)[5], 1e6]]))
    assert out[0] == pytest.approx([(t[2] + t[3]) / 2, t[5], 255.0])


def test_dark_negative_and_non_finite_colours_are_black_and_bright_ones_clip():
    n = 5
    table = np.full((n * n, n, 3), 200.0)
    table[0, 0] = 0.0  # the black point
    out = view_lut.apply(table, np.array([[0.0, 0.0, 0.0], [-1.0, -5.0, -0.1],
                                          [np.nan, np.nan, np.nan], [1e-9, 1e-9, 1e-9]]))
    assert np.all(out == 0.0)
    assert np.all(view_lut.apply(table, np.array([[1e30, np.inf, 1e9]])) == 200.0)


def test_a_table_of_the_wrong_shape_is_refused():
    with pytest.raises(ValueError, match="size"):
        view_lut.apply(np.zeros((10, 5, 3)), np.zeros((1, 3)))
