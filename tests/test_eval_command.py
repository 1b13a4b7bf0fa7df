"""`glados eval` end to end on a scene folder the test makes: the report, its JSON and images."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from glados.cli import main
from glados.io.images import save_png
from glados.render import render

from helpers.synthetic_scene import textured_room, three_cameras

PLAIN_SIFT = ["--set", "prior_settings.pointmap.affine_features=false"]  # rendered scenes: SIFT suffices


def _write_scene(folder):
    scene, cams = textured_room(), three_cameras(width=256, height=192)
    folder.mkdir(parents=True)
    views = {}
    for key, cam in zip(("view_a", "mid_1", "view_b"), cams):
        with torch.no_grad():
            rgb = render(scene, cam).rgb.clamp(0, 1).numpy()
        save_png(folder / f"{key}.png", (255 * rgb).round().astype(np.uint8))
        views[key] = {"K": cam.K.tolist(), "world_to_camera": cam.world_to_cam.tolist(), "resolution": [256, 192]}
    (folder / "scene.json").write_text(json.dumps({"name": "room", "views": views}))


@pytest.mark.slow
def test_eval_writes_a_report_with_every_variant_and_its_images(tmp_path, capsys):
    _write_scene(tmp_path / "scenes" / "room")
    report = tmp_path / "docs" / "room-eval.md"
    code = main(["--sessions", str(tmp_path / "sessions"), "eval", str(tmp_path / "scenes"), "-o", str(report),
                 "--preset", "test", "--no-video"])
    assert code == 0, capsys.readouterr().err
    text = report.read_text()
    assert "wall time:" in text
    for variant in ("full", "coarse only", "no anchor"):
        assert f"## {variant}" in text
    data = json.loads(report.with_suffix(".json").read_text())
    full = data["scenes"][0]["full"]
    assert not full["failed"]
    # the views were rendered from the scene the cameras see, so the inputs come back closely
    assert full["psnr_view_0"] > 25 and full["psnr_view_1"] > 25
    assert 0.0 <= full["holes"] <= 1.0
    assert math.isfinite(full["rotation_error_deg"]) and full["rotation_error_deg"] < 5.0
    assert "mid_1" in full["mid_frames"]
    # between the photos: the export at the real mid frame, after every stage, and off the path
    between = data["scenes"][0]["between"]
    mid = between["frames"]["mid_1"]
    assert mid["coverage"] > 0.5 and math.isfinite(mid["margin"]) and mid["nearer_photo"] in (0, 1)
    assert mid["margin"] == mid["psnr"] - mid["psnr_nearer_photo"]
    assert list(data["scenes"][0]["between_after_stage"]) == ["coarse", "expand", "mcs", "refine"]
    assert abs(data["scenes"][0]["between_after_stage"]["refine"]["frames"]["mid_1"]["psnr"] - mid["psnr"]) < 1.0
    assert set(data["scenes"][0]["off_path"]) == {"left", "right", "forward", "turn -15°", "turn +15°"}
    assert "## Between the photos" in text and "### Off the path" in text
    assert (tmp_path / "docs" / "room-eval" / "room_between.png").is_file()
    # every stage measured after it ran; later stages never repaint what the photos show
    after = data["scenes"][0]["after_stage"]
    assert list(after) == ["coarse", "expand", "mcs", "refine"]
    assert after["refine"]["holes"] <= after["coarse"]["holes"]
    assert all(math.isfinite(m["consistency"]) for m in after.values())
    assert data["scenes"][0]["observed_colour_change"] < 1e-6
    # the export, read as another program reads it, shows the photos as the scene does
    export = data["scenes"][0]["export"]
    assert abs(export["psnr_view_0"] - full["psnr_view_0"]) < 0.5 and export["intruding_splats"] == 0
    assert "## The export as another program reads it" in text
    assert "## After each stage" in text
    # images live in a folder named after the report, linked relative to it
    sheet = tmp_path / "docs" / "room-eval" / "room_contact.png"
    assert sheet.is_file() and "(room-eval/room_contact.png)" in text
    # the eval's sessions went where --sessions said, not beside the report
    assert any((tmp_path / "sessions").iterdir())
    assert not (tmp_path / "docs" / "room-eval-sessions").exists()


@pytest.mark.slow
def test_pictures_of_photos_only_for_the_scenes_named(tmp_path, capsys):
    _write_scene(tmp_path / "scenes" / "room")
    report = tmp_path / "out" / "report.md"
    code = main(["--sessions", str(tmp_path / "sessions"), "eval", str(tmp_path / "scenes"), "-o", str(report.parent),
                 "--preset", "test", "--pictures-for", "other_scene"])
    assert code == 0, capsys.readouterr().err
    images = {p.name for p in (tmp_path / "out" / "images").iterdir()}
    assert images == {"room_holes.png"}  # the plot shows no photo; the sheet and the video would
    assert "licence does not allow" in report.read_text()


def _write_box_room_scene(folder):
    """Two photos from one spot in a ray-cast room, B turned 100 degrees right of A."""
    from helpers.box_room import camera_R, intrinsics, render_room

    folder.mkdir(parents=True)
    K = intrinsics()
    views = {}
    for key, pose in (("view_a", (0.0, -10.0, 0.0)), ("view_b", (100.0, -12.0, 2.0))):
        R = camera_R(*pose)
        save_png(folder / f"{key}.png", render_room(R, K, texture=True))
        w2c = np.eye(4)
        w2c[:3, :3] = R
        views[key] = {"K": K.tolist(), "world_to_camera": w2c.tolist(), "resolution": [384, 288]}
    (folder / "scene.json").write_text(json.dumps({"name": "box", "views": views}))


@pytest.mark.slow
@pytest.mark.parametrize("intrinsics", [True, False])
def test_eval_layouts_only_reports_where_each_candidate_places_b(tmp_path, capsys, intrinsics):
    _write_box_room_scene(tmp_path / "scenes" / "box")
    report = tmp_path / "layouts.md"
    args = ["--sessions", str(tmp_path / "sessions"), "eval", str(tmp_path / "scenes"), "-o", str(report),
            "--preset", "test", "--set", "inputs.working_long_side=384", "--layouts-only", *PLAIN_SIFT]
    code = main(args + ([] if intrinsics else ["--no-intrinsics"]))
    assert code == 0, capsys.readouterr().err
    scene = json.loads(report.with_suffix(".json").read_text())["scenes"][0]
    assert scene["frame_confident"] and scene["has_intrinsics"] is intrinsics
    best = scene["layouts"][scene["best_candidate"]]
    assert best["rotation_error_deg"] < 5.0 and "B is turned 10" in best["layout"]
    text = report.read_text()
    assert "## Layouts: where the bridge places view B" in text and "| box | yes |" in text


@pytest.mark.slow
def test_eval_of_a_tour_reports_every_photo_and_every_link(tmp_path, capsys):
    _write_scene(tmp_path / "scenes" / "room")
    report = tmp_path / "tour.md"
    code = main(["--sessions", str(tmp_path / "sessions"), "eval", str(tmp_path / "scenes"), "-o", str(report),
                 "--preset", "test", "--no-video", "--tour", "view_a,mid_1,view_b",
                 # anchors on every link, as the pair's test has: what is tested is the tour's report (at the
                 # test preset's 128 px the overlapping photos alone land 11 degrees off: a pair too weak there)
                 "--set", "bridge.overlap_links=false"])
    assert code == 0, capsys.readouterr().err
    scene = json.loads(report.with_suffix(".json").read_text())["scenes"][0]
    assert scene["photos"] == 3 and scene["scene"] == "room (3-photo tour)"
    full = scene["full"]
    assert all(full[f"psnr_view_{i}"] > 25 for i in range(3)), full
    assert [ln["photos"] for ln in full["links"]] == [["view_0", "view_1"], ["view_1", "view_2"]]
    assert all(math.isfinite(ln["rotation_error_deg"]) and ln["rotation_error_deg"] < 5.0 for ln in full["links"])
    assert len(full["holes_along_path"]) == 2 * 200 - 1  # 200 poses per link, the middle photo once
    assert len(scene["export"]) >= 3 and "psnr_view_2" in scene["export"]
    text = report.read_text()
    assert "## Tours" in text and "| room (3-photo tour) |" in text


def test_eval_refuses_a_tour_of_images_the_folder_lacks(tmp_path, capsys):
    _write_scene(tmp_path / "scenes" / "room")
    code = main(["--sessions", str(tmp_path / "s"), "eval", str(tmp_path / "scenes"), "-o", str(tmp_path / "r"),
                 "--tour", "view_a,mid_9,view_b"])
    assert code == 3 and "no image named mid_9" in capsys.readouterr().err
