"""Camera similarity (the paper's equation 3, with the sign of the distance term corrected)."""

import numpy as np
import pytest

from addon.core.similarity import MAX_REFERENCES, camera_similarity, rank_references


def test_identical_cameras_score_one():
    assert camera_similarity((1, 2, 3), (0, 1, 0), (1, 2, 3), (0, 5, 0), 2.0) == pytest.approx(1.0)


def test_similarity_falls_with_distance_and_angle():
    base = camera_similarity((0, 0, 0), (1, 0, 0), (0, 0, 0), (1, 0, 0), 4.0)
    farther = camera_similarity((0, 0, 0), (1, 0, 0), (1, 0, 0), (1, 0, 0), 4.0)
    turned = camera_similarity((0, 0, 0), (1, 0, 0), (0, 0, 0), (1, 1, 0), 4.0)
    assert base > farther and base > turned
    assert farther == pytest.approx(1.0 - 0.25)
    assert turned == pytest.approx(np.sqrt(0.5))


def test_ranking_keeps_at_most_three_and_breaks_ties_in_caller_order():
    centres = np.array([[0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [5, 0, 0]], float)
    order = rank_references((0, 0, 0), (1, 0, 0), centres, diagonal=2.0, focus_distance=10.0)
    assert len(order) == MAX_REFERENCES
    assert order.tolist() == [0, 1, 2]  # four equal scores: first come first; the far one last


def test_a_cube_that_sees_the_focus_from_the_camera_side_ranks_first():
    centres = np.array([[3.0, 0, 0], [1.0, 0, 0]])  # behind and in front of the focus at x = 2
    order = rank_references((0, 0, 0), (1, 0, 0), centres, diagonal=8.0, focus_distance=2.0)
    assert order[0] == 1


def test_non_positive_diagonal_is_refused():
    with pytest.raises(ValueError):
        camera_similarity((0, 0, 0), (1, 0, 0), (0, 0, 0), (1, 0, 0), 0.0)
