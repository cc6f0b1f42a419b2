"""The viewpoint grid, the 9-D direction label and the choice of the best view."""

from __future__ import annotations

import numpy as np
import pytest

from fruitnet.active.grid import (
    ViewGrid,
    best_view,
    combine_score,
    direction_label,
    moves_needed,
    neighbour_directions,
)


def test_grid_offsets_span_the_seed_grid_centred_on_the_start():
    grid = ViewGrid()
    off = grid.offsets
    assert off.shape == (75, 3) and len(grid) == 75
    assert sorted(set(off[:, 0])) == [-60, -30, 0, 30, 60]
    assert sorted(set(off[:, 1])) == [-60, -30, 0, 30, 60]
    assert sorted(set(off[:, 2])) == [-30, 0, 30]
    assert len({tuple(o) for o in off}) == 75
    assert grid.center_index == 37 and not off[grid.center_index].any()
    # documented order: i = (ix * ny + iy) * nz + iz
    assert off[(4 * 5 + 0) * 3 + 2].tolist() == [60, -60, 30]
    assert ViewGrid.from_dict(grid.to_dict()) == grid
    assert ViewGrid((3, 3, 1), 50.0).offsets[:, 0].max() == 50


@pytest.mark.parametrize("shape", [(4, 5, 3), (5, 5), (5, 0, 3)])
def test_grid_refuses_shapes_without_a_centre(shape):
    with pytest.raises(ValueError, match="odd positive"):
        ViewGrid(shape)


def test_direction_label_sums_to_every_grid_offset_in_clipped_steps():
    for offset in ViewGrid().offsets:
        label = direction_label(offset)
        steps = label.reshape(3, 3)
        assert label.shape == (9,)
        np.testing.assert_allclose(steps.sum(0), offset)
        assert np.abs(steps).max() <= 30.0
        # front-loaded: each step moves as far as allowed toward what remains
        np.testing.assert_allclose(steps[0], np.clip(offset, -30, 30))


def test_direction_label_of_an_off_grid_offset_and_its_limits():
    steps = direction_label([75.0, -10.0, 44.0]).reshape(3, 3)
    assert steps.tolist() == [[30, -10, 30], [30, 0, 14], [15, 0, 0]]
    assert direction_label([0, 0, 0]).tolist() == [0.0] * 9
    assert direction_label([50, 0, 0], steps=2, step_mm=25).tolist() == [25, 0, 0, 25, 0, 0]
    with pytest.raises(ValueError, match="needs 4 steps"):
        direction_label([91.0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        direction_label([np.nan, 0, 0])


def test_best_view_skips_unreachable_views_and_prefers_the_nearest_of_equals():
    grid = ViewGrid()
    off = grid.offsets
    scores = np.full(75, 0.2)
    far = int(np.flatnonzero((off == [60, 60, 30]).all(1))[0])
    near = int(np.flatnonzero((off == [30, 0, 0]).all(1))[0])
    scores[far] = scores[near] = 0.9
    assert best_view(scores, grid) == near  # one move beats two for the same score
    scores[near] = np.nan  # unreachable
    assert best_view(scores, grid) == far
    flat = np.full(75, 0.5)
    assert best_view(flat, grid) == grid.center_index  # nothing better: stay
    flat[0] = 0.5004  # within the tolerance of equal: still stay
    assert best_view(flat, grid) == grid.center_index
    flat[0] = 0.51
    assert best_view(flat, grid) == 0
    with pytest.raises(ValueError, match="no reachable"):
        best_view(np.full(75, np.nan), grid)
    with pytest.raises(ValueError, match="74 scores"):
        best_view(np.zeros(74), grid)


def test_scores_moves_and_neighbours():
    assert combine_score("visibility", 0.5, 0.9) == 0.5
    assert combine_score("confidence", 0.5, 0.9) == 0.9
    assert combine_score("product", 0.5, 0.9) == pytest.approx(0.45)
    with pytest.raises(ValueError, match="unknown view score"):
        combine_score("sharpness", 0.5, 0.9)
    assert moves_needed([0, 0, 0]) == 0 and moves_needed([60, -30, 0]) == 2
    assert moves_needed([31, 0, 0]) == 2 and moves_needed([30.0000001, 0, 0]) == 1
    n26, n6 = neighbour_directions(26), neighbour_directions(6)
    assert n26.shape == (26, 3) and n6.shape == (6, 3)
    assert len({tuple(d) for d in n26}) == 26 and not (n26 == 0).all(1).any()
    assert set(np.unique(n26)) == {-30.0, 0.0, 30.0}
    assert (np.abs(n6).sum(1) == 30).all()
