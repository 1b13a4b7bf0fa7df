"""A tour of four photos end to end on a textured box room the test
ray-casts from one spot in four directions 80 degrees apart (each photo sees 65 degrees, so
no two consecutive photos share a pixel), with known poses."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from glados.settings.files import load_config
from glados.eval import metrics as M
from glados.eval.export_check import photo_views_as_others_see_them
from glados.eval.layouts import best_candidate, layout_table
from glados.export import export_scene
from glados.io.images import save_png
from glados.pipeline import Pipeline
from glados.sessions.store import InputSpec, SessionStore
from glados.stages.common import resize_image

from helpers.box_room import camera_R, intrinsics, render_room

# rendered scenes: plain SIFT suffices, and on the box's blotchy walls 50 verified matches tie
# a photo to its anchor as surely as the default 80 do on photos
POINTMAP = ["prior_settings.pointmap.affine_features=false", "prior_settings.pointmap.pair_min_matches=50"]
# the test preset's 20 coarse fit steps leave the photos at about 25 dB; the cpu preset's
# photo splats and a longer fit keep them
PHOTOS_KEPT = ["coarse.fit_steps=150", "coarse.photo_splat_size=0.5", "coarse.photo_splat_opacity=0.95"]
SIZE = (512, 384)
POSES = [(240.0, -8.0, 0.0), (320.0, -10.0, 0.0), (40.0, -7.0, 0.0), (120.0, -9.0, 0.0)]  # yaw, pitch, roll


def _w2c(R: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = R
    return m


@pytest.mark.slow
def test_a_four_photo_tour_completes_with_every_photo_kept(tmp_path):
    K = intrinsics(400.0, SIZE)
    photos, truth = [], []
    for i, pose in enumerate(POSES):
        R = camera_R(*pose)
        save_png(tmp_path / f"room_{i}.png", render_room(R, K, size=SIZE, texture=True))
        photos.append(tmp_path / f"room_{i}.png")
        truth.append(_w2c(R))
    sessions, out = tmp_path / "sessions", tmp_path / "out"
    cfg = load_config("test", overrides=["inputs.working_long_side=512", *POINTMAP, *PHOTOS_KEPT])
    session = SessionStore(sessions).create([InputSpec(p, K) for p in photos], cfg, seed=0)
    pipe = Pipeline(session)
    bridge = pipe.run_stage("bridge")
    assert len(bridge.links) == 3
    # the true layout is among each link's hypotheses; the user picks it (the box's four-fold
    # symmetry leaves the judge no way to tell its walls apart)
    for l, link in enumerate(bridge.links):
        rows = layout_table(link.layouts, link.scores, truth[l], truth[l + 1])
        best = best_candidate(rows)
        assert best is not None and rows[best]["rotation_error_deg"] < 5.0, (l, rows)
        with session.locked():
            session.set_choice("anchor", best, link=l)
    assert pipe.run_all() == ["coarse", "expand", "mcs", "refine"]
    export_scene(session, out, video=True, video_frames=VIDEO_PER_LINK)
    state = pipe.final_state()
    assert all(ln.anchor is not None for ln in state.links)
    assert not state.reports["coarse"]["failed"], state.reports["coarse"]["failures"]
    assert [ln["registered"] for ln in state.reports["coarse"]["links"]] == [True] * 3

    # every photo from the export, as another program reads scene.ply + cameras.json
    views = photo_views_as_others_see_them(out / "scene.ply", out / "cameras.json", 4)
    assert [name for name, _ in views] == [p.name for p in photos]
    scores = []
    for (name, rgb), key, photo in zip(views, session.photo_keys, state.photos):
        cam = state.cameras[key]
        scores.append(M.psnr(rgb, resize_image(photo, (cam.width, cam.height))))
    print("PSNR of each photo from the export:", " / ".join(f"{v:.2f}" for v in scores))
    assert min(scores) >= 35.0, scores

    # the coarse stage put each photo where it was (relative to the one before)
    for l in range(3):
        a, b = state.cameras[f"view_{l}"], state.cameras[f"view_{l + 1}"]
        assert M.rotation_error_deg(a.world_to_cam, b.world_to_cam, truth[l], truth[l + 1]) < 5.0
    cams = json.loads((out / "cameras.json").read_text())
    assert [c["img_name"] for c in cams[:4]] == [p.name for p in photos]
    assert torch.isfinite(state.gaussians.means).all()
    _the_video_walks_the_whole_tour(out, views)


VIDEO_PER_LINK = 5


def _the_video_walks_the_whole_tour(out, photo_views) -> None:
    """path.mp4 as a player decodes it: one frame per pose of the whole tour, passing every
    photo's view in order (photo i at frame i * (per link - 1): a shared pose is shown once)."""
    import imageio_ffmpeg

    frames = imageio_ffmpeg.read_frames(str(out / "path.mp4"))
    meta = next(frames)
    w, h = meta["size"]
    decoded = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in frames]
    assert len(decoded) == 3 * (VIDEO_PER_LINK - 1) + 1
    for i, (_, rgb) in enumerate(photo_views):
        frame = torch.from_numpy(decoded[i * (VIDEO_PER_LINK - 1)][: rgb.shape[0], : rgb.shape[1]].copy()).float() / 255
        assert M.psnr(frame, rgb) > 30.0, i  # H.264 of the export's own view of photo i
        if i:  # and not the photo before it: the video moves on
            assert M.psnr(frame, photo_views[i - 1][1]) < 20.0, i


@pytest.mark.slow
def test_photos_that_overlap_are_linked_by_their_own_geometry(tmp_path):
    """Three rendered views of one room, 10-20 degrees apart: each link's photos share
    hundreds of verified matches, so the bridge makes no anchor for them and the coarse stage
    places them by their measured geometry alone."""
    from glados.render import render as render_scene
    from glados.sessions.store import SessionError

    from helpers.synthetic_scene import textured_room, three_cameras

    WORKING_256 = ["inputs.working_long_side=256"]  # the photos as they are: 128 px is too few for the geometry

    scene, cams = textured_room(), three_cameras(width=256, height=192)
    photos = []
    for i, cam in enumerate(cams):
        with torch.no_grad():
            rgb = render_scene(scene, cam).rgb.clamp(0, 1).numpy()
        save_png(tmp_path / f"v{i}.png", (255 * rgb).round().astype(np.uint8))
        photos.append(InputSpec(tmp_path / f"v{i}.png", cam.K))
    session = SessionStore(tmp_path / "s").create(photos, load_config("test", overrides=WORKING_256), seed=0)
    pipe = Pipeline(session)
    links = pipe.run_stage("bridge").links
    assert all(ln.overlap is not None and ln.overlap["verified"] >= 80 and not ln.candidates for ln in links), \
        [ln.overlap for ln in links]
    with session.locked(), pytest.raises(SessionError, match="photos 1 and 2 overlap"):
        session.set_choice("anchor", 0, link=0)
    state = pipe.run_stage("coarse")
    rep = state.reports["coarse"]
    assert not rep["failed"], rep["failures"]
    assert set(state.cameras) == {"view_0", "view_1", "view_2"}  # no anchor cameras
    assert [ln["anchor"] for ln in rep["links"]] == [False, False]
    for l in range(2):
        truth_a, truth_b = cams[l].world_to_cam, cams[l + 1].world_to_cam
        got_a, got_b = state.cameras[f"view_{l}"], state.cameras[f"view_{l + 1}"]
        assert M.rotation_error_deg(got_a.world_to_cam, got_b.world_to_cam, truth_a, truth_b) < 2.0
    # and with the setting off, every link is bridged by anchors as before
    cfg = load_config("test", overrides=[*WORKING_256, "bridge.overlap_links=false"])
    other = SessionStore(tmp_path / "s2").create(photos, cfg, seed=0)
    assert all(ln.candidates and ln.overlap is None for ln in Pipeline(other).run_stage("bridge").links)
