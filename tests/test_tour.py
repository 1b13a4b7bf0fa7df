"""A tour's names and its path through the photos (glados.tour, pure)."""

from __future__ import annotations

import numpy as np
import pytest

from glados.camera import look_at, trajectory
from glados.stages.common import nearest_link
from glados.tour import (LEGACY_KEYS, anchor_key, anchor_link, link_views, photo_index, photo_key, tour_path,
                         view_order)


def _cams(n: int):
    return [look_at((float(i), 0.0, 0.0), (float(i) + 0.3 * (i % 2), 0.0, 1.0), width=32, height=24) for i in range(n)]


def test_a_pair_is_a_one_link_tour():
    a, b = _cams(2)
    path = tour_path([a, b], 7)
    ref = trajectory(a, b, 7)
    assert len(path) == 7 and path.links == [0] * 7
    for got, want in zip(path.cameras, ref):
        np.testing.assert_array_equal(got.world_to_cam, want.world_to_cam)


def test_the_path_passes_every_photo_in_order_once():
    cams = _cams(4)
    path = tour_path(cams, 5)
    assert len(path) == 3 * 5 - 2  # the photo between two links is one pose, not two
    assert path.links == [0] * 5 + [1] * 4 + [2] * 4
    at = [i for i, c in enumerate(path.cameras) if any(np.allclose(c.center, p.center) for p in cams)]
    assert at == [0, 4, 8, 12]
    for i, cam in zip(at, cams):
        np.testing.assert_allclose(path.cameras[i].R, cam.R, atol=1e-9)
    inner = path.interior()
    assert len(inner) == len(path) - 2 and inner.links[0] == 0 and inner.links[-1] == 2
    with pytest.raises(ValueError):
        tour_path(cams[:1], 5)


def test_names_along_the_tour():
    assert view_order(3) == ["view_0", "anchor_0", "view_1", "anchor_1", "view_2"]
    assert view_order(3, with_anchors=False) == ["view_0", "view_1", "view_2"]
    assert link_views(1) == ("view_1", "anchor_1", "view_2")
    assert photo_index(photo_key(6)) == 6
    with pytest.raises(ValueError):
        photo_index("anchor_0")
    assert anchor_link(anchor_key(5)) == 5
    with pytest.raises(ValueError):
        anchor_link("view_1")
    assert LEGACY_KEYS == {"view_a": "view_0", "view_b": "view_1", "anchor": "anchor_0"}


def test_a_view_is_filled_beside_the_photos_of_the_link_it_is_on():
    cams = _cams(4)
    middle_of_link_2 = trajectory(cams[2], cams[3], 5)[2]
    assert nearest_link(cams, middle_of_link_2) == 2
    assert nearest_link(cams, cams[0]) == 0
