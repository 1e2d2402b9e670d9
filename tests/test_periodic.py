"""Wrapping into the periodic cell (granmod.periodic), the one home of it."""

from __future__ import annotations

import numpy as np
import pytest

from granmod.contacts import find_contacts
from granmod.periodic import wrap_into_cell

SHEARED = np.array([[2.0, 0.7], [0.0, 1.5]])


def _inside(y, H):
    return np.all(np.floor(np.linalg.solve(H, y.T).T) == 0)


@pytest.mark.parametrize("H", [np.eye(2) * 3.0, SHEARED, np.diag([1.0, 2.0, 3.0])])
def test_wrapped_points_are_inside_and_images_restore_them(H):
    rng = np.random.default_rng(4)
    d = H.shape[0]
    x = rng.uniform(-7, 9, (500, d)) @ H.T
    y, image = wrap_into_cell(x, H)
    assert image.dtype == np.int64
    assert np.any(image != 0)
    assert _inside(y, H)
    np.testing.assert_allclose(y + image @ H.T, x, atol=1e-12 * np.abs(x).max())
    y2, image2 = wrap_into_cell(y, H)  # wrapping again changes nothing
    np.testing.assert_array_equal(y2, y)
    assert not np.any(image2)


def test_points_inside_are_returned_bit_for_bit():
    x = np.array([[0.1, 0.2], [1.9999999999999998, 1.4999999999999998], [0.0, 0.0]])
    y, image = wrap_into_cell(x, SHEARED)
    np.testing.assert_array_equal(y, x)
    assert not np.any(image)
    assert y is not x


def test_round_off_at_the_far_face_goes_to_the_near_face():
    """``-1e-18`` lies in the image ``-1``, but its wrapped coordinate ``1 - 1e-18`` rounds to
    the far face 1, which would wrap again: it goes to the near face 0 of image 0 instead
    (a move by round-off only)."""
    H = np.eye(2)
    y, image = wrap_into_cell([[-1e-18, 0.5]], H)
    assert y.tolist() == [[0.0, 0.5]]
    assert image.tolist() == [[0, 0]]
    assert _inside(y, H)
    np.testing.assert_allclose(y + image @ H.T, [[-1e-18, 0.5]], atol=1e-15)


def test_contacts_of_unwrapped_positions_are_those_of_the_wrapped_ones():
    """The contact search wraps through wrap_into_cell: moving particles by whole cells
    changes the shifts, never the branch vectors."""
    rng = np.random.default_rng(0)
    H = SHEARED * 3
    x = rng.uniform(0, 1, (60, 2)) @ H.T
    r = np.full(60, 0.3)
    moved = x + rng.integers(-3, 4, (60, 2)) @ H.T
    branch = []
    for pos in (x, moved):
        con, shifts = find_contacts(pos, r, H, gap_tolerance=0.2)
        l = pos[con[:, 1]] + shifts @ H.T - pos[con[:, 0]]
        order = np.lexsort((con[:, 1], con[:, 0]))
        branch.append((con[order], np.round(l[order], 9)))
    np.testing.assert_array_equal(branch[0][0], branch[1][0])
    np.testing.assert_allclose(branch[0][1], branch[1][1], atol=1e-8)
