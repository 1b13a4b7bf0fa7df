"""The top-down layout map and the one-line reading that come with every anchor candidate."""

import numpy as np
import pytest
from PIL import Image

from app.layout_map import BACKGROUND, COLOURS, FILL_ALPHA, beside_map, layout_map, layout_reading, normalise_layout
from glados.geometry.panorama import yaw_matrix

K = [[230.4, 0.0, 127.5], [0.0, 230.4, 95.5], [0.0, 0.0, 1.0]]  # 256x192 working copy, ~58° wide


def rotation_layout(yaw: float, centre=(0.0, 0.0, 0.0)) -> dict:
    """A layout as the vanishing-point hypotheses record it (B at A's spot unless ``centre``)."""
    side = "right" if yaw > 0 else "left"
    return {"layout": f"B is turned {abs(yaw):.0f}° {side} of A, standing where A stood", "source": "manhattan",
            "yaw_b_deg": yaw, "R_b": yaw_matrix(yaw).T.tolist(), "centre_b": list(centre), "K_a": K, "K_b": K,
            "K_anchor": [[150.0, 0.0, 199.5], [0.0, 150.0, 95.5], [0.0, 0.0, 1.0]],
            "R_anchor": yaw_matrix(yaw / 2).T.tolist(), "anchor_size": [400, 192], "share_a": 0.3, "share_b": 0.3}


def fov_layout(yaw_b: float) -> dict:
    """A field-of-view guess as the panoramic bridge records it (A's half fov 29°, gap 24°)."""
    s = np.sign(yaw_b)
    return {"layout": f"B {'right' if s > 0 else 'left'} of A, gap 0.40, patch 4", "yaw_anchor_deg": s * (29 + 12),
            "yaw_b_deg": yaw_b, "gap_deg": 24.0, "share_a": 0.3, "share_b": 0.3}


def colour_mask(img: np.ndarray, name: str, tol: int = 24) -> np.ndarray:
    """Pixels of ``name``'s wedge: its outline colour or its fill over the background."""
    c = np.asarray(COLOURS[name], float)
    fill = (1 - FILL_ALPHA) * np.asarray(BACKGROUND, float) + FILL_ALPHA * c
    d = img.astype(float)
    return (np.abs(d - c).max(-1) < tol) | (np.abs(d - fill).max(-1) < tol)


def halves(mask: np.ndarray) -> dict[str, int]:
    h, w = mask.shape
    return {"left": int(mask[:, : w // 2].sum()), "right": int(mask[:, w // 2:].sum()),
            "top": int(mask[: h // 2].sum()), "bottom": int(mask[h // 2:].sum())}


@pytest.mark.parametrize("make", [rotation_layout, fov_layout], ids=["manhattan", "field-of-view"])
def test_b_turned_90_right_points_right_and_a_points_up(make):
    img = layout_map(make(90.0), size=(160, 160))
    assert img.shape == (160, 160, 3) and img.dtype == np.uint8
    b, a = halves(colour_mask(img, "B")), halves(colour_mask(img, "A"))
    assert b["right"] > 300 and b["right"] > 10 * max(b["left"], 1), b
    assert a["top"] > 300 and a["top"] > 10 * max(a["bottom"], 1), a
    assert colour_mask(img, "anchor", tol=40).sum() > 20  # the anchor's dashed outline is drawn


@pytest.mark.parametrize("make", [rotation_layout, fov_layout], ids=["manhattan", "field-of-view"])
def test_b_turned_left_points_left(make):
    b = halves(colour_mask(layout_map(make(-80.0)), "B"))
    assert b["left"] > 300 and b["left"] > 10 * max(b["right"], 1), b


def test_b_turned_180_points_down():
    b = halves(colour_mask(layout_map(rotation_layout(180.0)), "B"))
    assert b["bottom"] > 300 and b["bottom"] > 10 * max(b["top"], 1), b


def test_b_standing_elsewhere_is_drawn_at_its_centre():
    img = layout_map(rotation_layout(0.0, centre=(3.0, 0.0, 0.0)), size=(200, 200))
    b, a = halves(colour_mask(img, "B")), halves(colour_mask(img, "A"))
    assert b["right"] > 5 * max(b["left"], 1) and a["left"] > 5 * max(a["right"], 1), (a, b)


def test_readings():
    assert layout_reading(rotation_layout(107.3)) == "B is turned 107° right of A, standing where A stood"
    assert layout_reading(fov_layout(82.0)) == "B is turned 82° right of A, standing where A stood (field-of-view guess)"
    assert layout_reading(fov_layout(-82.0)).startswith("B is turned 82° left of A")
    overlap = {"layout": "A turned 0.50 of the way to B (the views overlap)", "turn": 0.5, "share_a": 0.5}
    assert layout_reading(overlap) == "the photos overlap: B placed by their matches"
    unnamed = dict(rotation_layout(90.0, centre=(2.0, 0.0, 0.0)), layout=None)
    assert layout_reading(unnamed) == "B is turned 90° right of A, 2.0 m away"


def test_normalised_field_of_view_layout_is_the_yaw_rotation():
    m = normalise_layout(fov_layout(82.0))
    assert np.allclose(m.R_b, yaw_matrix(82.0).T) and np.allclose(m.R_anchor, yaw_matrix(41.0).T)
    assert np.allclose(m.centre_b, 0)
    f_b = (m.R_b.T @ [0, 0, 1.0])
    assert f_b[0] > 0.95  # B looks right (+x) in A's frame
    from app.layout_map import half_fov_deg

    assert half_fov_deg(m.K_a) == pytest.approx(29.0, abs=0.05) and half_fov_deg(m.K_b) == pytest.approx(29.0, abs=0.05)


def test_maps_of_incomplete_layouts_still_draw():
    for lay in ({"layout": "A turned 0.50 of the way to B (the views overlap)", "turn": 0.5}, {}, None):
        img = layout_map(lay, size=(120, 90))
        assert img.shape == (90, 120, 3)
        assert colour_mask(img, "A").sum() > 100 and colour_mask(img, "B").sum() == 0


def test_beside_map_keeps_the_candidate_and_adds_the_map():
    cand = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    out = beside_map(cand, rotation_layout(90.0))
    assert out.shape[0] == 96 and out.shape[1] > 128 + 90
    assert np.array_equal(out[:, :128], cand)
    assert colour_mask(out[:, 128:], "B").sum() > 100


def test_gallery_items_carry_map_and_reading_and_old_sessions_still_show():
    from app.ui_text import gallery_items as _gallery, score_table as _score_table
    from app.workflow import _layouts

    img = np.zeros((48, 64, 3), np.uint8)
    scores = [{"total": 0.91, "terms": {"support": 0.9}}, {"total": 0.5}]
    new = {"images": [img, img], "scores": scores, "layouts": _layouts([rotation_layout(90.0)], 2),
           "anchor": 0, "judge_pick": 0}
    (path0, cap0), (path1, cap1) = _gallery(new)  # files for the page (app.page_files)
    im0, im1 = (np.asarray(Image.open(p)) for p in (path0, path1))
    assert im0.shape[1] > 64 and "score 0.91" in cap0 and "B is turned 90° right of A" in cap0
    assert np.array_equal(im1, img) and cap1 == "#1  score 0.50"  # a layout missing from the list: just the candidate
    assert "B is turned 90° right" in _score_table(new)
    old = dict(new, layouts=_layouts(None, 2))
    assert old["layouts"] is None and [c for _, c in _gallery(old)] == ["#0  score 0.91", "#1  score 0.50"]
    assert "support" in _score_table(old)
