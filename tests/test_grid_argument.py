"""``--grid X,Y,Z:STEP:I0-I1:J0-J1`` of incision_plan and plan_client: index ranges on either side of the origin."""

from __future__ import annotations

import numpy as np
import pytest

from incision_planner.apps.plan import parse_grid


def test_negative_index_ranges_give_the_grid_around_the_origin() -> None:
    grid = parse_grid("0.1,0.2,0.3:0.01:-3-3:-2--1")
    assert grid.i_range == (-3, 3) and grid.j_range == (-2, -1)
    points = grid.candidates().points
    assert points.shape == (7 * 2, 3)
    # eq 28: origin + i step y + j step z; every point's offsets are the integer indices times the step
    offsets = (points - np.array([0.1, 0.2, 0.3])) / 0.01
    assert np.allclose(offsets[:, 0], 0.0)
    assert sorted({round(v) for v in offsets[:, 1]}) == list(range(-3, 4))
    assert sorted({round(v) for v in offsets[:, 2]}) == [-2, -1]
    assert np.allclose(offsets, np.round(offsets))


def test_the_positive_form_is_unchanged() -> None:
    grid = parse_grid("0,0,0:0.005:1-10:1-6")
    assert (grid.i_range, grid.j_range, grid.step) == ((1, 10), (1, 6), 0.005)


@pytest.mark.parametrize(("text", "named"), [("0,0,0:0.01:1-2-3:1-2", "I0-I1"), ("0,0,0:0.01:1-2:a-2", "J0-J1"),
                                             ("0,0,0:0.01:1:1-2", "I0-I1")])
def test_a_bad_range_names_its_field(text: str, named: str) -> None:
    with pytest.raises(SystemExit, match=named):
        parse_grid(text)
